#!/usr/bin/env bash
# The low-latency model (issue "Live"): the `small` backbone with causal padding (no future frame in any
# convolution, so the output of a frame depends only on frames up to it), trained from scratch, then the
# shipped style-branch recipe (decoder FiLM) on top of it. Stream mode can then run with a short hop and
# no lookahead without losing what chunk mode gives (measured by `morphostyle bench --weights $RUN/weights`).
#
#   bash scripts/train_live.sh                  # RUN=runs/live, STEPS=2400 per stage, 1 thread
#   RUN=runs/live PYTHON="python" STEPS=2400 THREADS=1 bash scripts/train_live.sh
#
# Resumable: a finished stage is skipped, a cut one resumes from its last state. Writes $RUN/backbone/,
# $RUN/base/ (the shipped auxiliary checkpoints beside the new backbone), $RUN/style/ and $RUN/weights/
# (backbone + style + presets: a folder `serve --weights` and `bench --weights` take).
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_WAIT_POLICY=PASSIVE HF_HUB_OFFLINE=1
RUN=${RUN:-runs/live} STEPS=${STEPS:-2400} THREADS=${THREADS:-1}
PY=${PYTHON:-python}
LIVE="--set backbone.padding=causal --set backbone.lookahead=0"
SHIPPED="--lr 3e-4 --set loss.w_style=1.0 --set loss.style_ramp_epochs=0 --set loss.w_supcon=0.5 --set loss.w_content=1.0 --set mpsm.decoder_film=true"
WEIGHTS=${WEIGHTS:-morphostyle/model/weights}
[ -d "$WEIGHTS" ] || WEIGHTS=model/weights
mkdir -p "$RUN"

stage() {  # stage NAME OUT ARGS...: train unless OUT/NAME.safetensors exists, resuming a cut run
    local name=$1 out=$2; shift 2
    [ -f "$out/$name.safetensors" ] && return 0
    local resume=""
    [ -d "$out/last" ] && resume="--resume"
    # shellcheck disable=SC2086
    $PY -m morphostyle.cli train "$name" --config small --out "$out" --threads "$THREADS" --no-progress $resume "$@" \
        >> "$out.out" 2>&1
}

# shellcheck disable=SC2086
stage backbone "$RUN/backbone" --steps "$STEPS" --lr 6e-4 --val-every 400 --save-every 200 $LIVE
mkdir -p "$RUN/base" "$RUN/weights"
for f in alignment style_classifier_a style_classifier_b content_classifier text2shape; do
    cp -f "$WEIGHTS/$f.safetensors" "$RUN/base/"
done
cp -f "$RUN/backbone/backbone.safetensors" "$RUN/base/"
# shellcheck disable=SC2086
stage style "$RUN/style" --weights "$RUN/base" --steps "$STEPS" --val-every 400 --save-every 100 $SHIPPED $LIVE
cp -f "$RUN/backbone/backbone.safetensors" "$RUN/style/style.safetensors" "$RUN/style/presets.safetensors" "$RUN/weights/"
echo "live model: $RUN/weights"
