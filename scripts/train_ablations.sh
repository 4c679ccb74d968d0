#!/usr/bin/env bash
# Train the paper's ablations of the style branch (issue 5) in the `small` configuration: each is the
# shipped style run's command (model/weights/README.md) with one configuration change, on the shipped
# backbone, alignment model and classifiers. Each run's log and last state go to runs/ablation-NAME/
# (git-ignored; resumable with --resume), and its style.safetensors + presets.safetensors are copied to
# model/weights/ablations/NAME/, which `morphostyle eval --ablations model/weights/ablations` reads.
#
#   bash scripts/train_ablations.sh [NAME ...]     # default: all seven; two lanes share the cores
#
# Names: concat adain no-gate no-routing k22 no-contrastive no-shape-loss; and the sweeps rank-4 rank-64
# k4 dropout-0.3 (copied to model/weights/sweeps/NAME instead). Each run takes 8-12 min at 1 thread on
# this project's 2-core machine (two at a time).
# The committed ablations and sweeps were trained on the first backbone (2026-12-12) and live in
# model/weights/v1/ beside it; runs of this script on the shipped backbone go to model/weights/ablations/.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_WAIT_POLICY=PASSIVE HF_HUB_OFFLINE=1

declare -A CHANGE=(
    [concat]="--set mpsm.injection=concat"
    [adain]="--set mpsm.injection=adain"
    [no-gate]="--set mpsm.use_gate=false"
    [no-routing]="--set routing.enabled=false"
    [k22]="--set routing.k=22"
    [no-contrastive]="--set loss.w_supcon=0.0"
    [no-shape-loss]="--set loss.w_bone=0.0 --set loss.w_dir=0.0 --set loss.w_mag=0.0"
    # sweeps (issue 5: rank, K, style dropout), copied to model/weights/sweeps/NAME
    [rank-4]="--set mpsm.rank=4"
    [rank-64]="--set mpsm.rank=64"
    [k4]="--set routing.k=4"
    [dropout-0.3]="--set style_encoder.dropout_p=0.3"
)
# The shipped run's overrides (the no-contrastive change replaces its w_supcon).
SHIPPED="--lr 3e-4 --set loss.w_style=1.0 --set loss.style_ramp_epochs=0 --set loss.w_supcon=0.5 --set loss.w_content=1.0"

one() {
    local name=$1 run=runs/ablation-$1 dest=model/weights/ablations/$1 resume=""
    case $name in rank-*|k4|dropout-*) dest=model/weights/sweeps/$name ;; esac
    mkdir -p runs "$dest"
    [ -d "$run/last" ] && resume="--resume"
    # shellcheck disable=SC2086
    morphostyle train style --config small --out "$run" --steps 1200 --val-every 400 \
        --save-every 100 --threads 1 --no-progress $resume $SHIPPED ${CHANGE[$name]} > "runs/ablation-$name.log" 2>&1
    cp "$run/style.safetensors" "$run/presets.safetensors" "$dest/"
    echo "ablation $name: done -> $dest"
}

names=("$@")
[ ${#names[@]} -gt 0 ] || names=(concat adain no-gate no-routing k22 no-contrastive no-shape-loss)
for n in "${names[@]}"; do [ -n "${CHANGE[$n]:-}" ] || { echo "unknown ablation '$n' (one of: ${!CHANGE[*]})" >&2; exit 2; }; done
lane() { for n in "$@"; do one "$n"; done; }
a=() b=()
for i in "${!names[@]}"; do if (( i % 2 == 0 )); then a+=("${names[$i]}"); else b+=("${names[$i]}"); fi; done
lane "${a[@]}" & pa=$!
[ ${#b[@]} -gt 0 ] && lane "${b[@]}"
wait $pa
