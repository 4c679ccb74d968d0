#!/usr/bin/env bash
# Style-stage design experiments (docs/model.md, "Style that shows"): the shipped recipe and candidate
# designs, each trained for the same number of steps on the shipped backbone and auxiliaries, with a
# style-branch snapshot (style + presets) every SNAP steps, then every snapshot measured on the
# validation split (classifier B's requested-style rate and the content classifier's accuracy at
# alpha 0.5 and 1). Runs go to $RUNS/exp-NAME/ (log.jsonl, last/, snapshots/STEP/, val-STEP/report.json);
# the script is resumable: a finished run or a measured snapshot is skipped, a cut run resumes.
#
#   bash scripts/style_experiments.sh [NAME ...]            # default: every candidate, one after another
#   STEPS=2400 SNAP=400 RUNS=runs THREADS=1 bash scripts/style_experiments.sh film
#   python scripts/plot_style_curves.py runs/exp-*          # docs/img/style_curves.png
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_WAIT_POLICY=PASSIVE HF_HUB_OFFLINE=1
STEPS=${STEPS:-2400} SNAP=${SNAP:-400} RUNS=${RUNS:-runs} THREADS=${THREADS:-1}
PY=${PYTHON:-python}

# The recipes (the shipped run's overrides and each candidate's change): scripts/style_recipes.sh.
# shellcheck source=scripts/style_recipes.sh
source scripts/style_recipes.sh

one() {
    local name=$1 run=$RUNS/exp-$1 resume=""
    mkdir -p "$run"
    if [ ! -f "$run/style.safetensors" ]; then
        [ -d "$run/last" ] && resume="--resume"
        # shellcheck disable=SC2086
        $PY -m morphostyle.cli train style --config small --out "$run" --steps "$STEPS" --val-every "$SNAP" \
            --save-every 100 --snapshot-every "$SNAP" --threads "$THREADS" --no-progress $resume $SHIPPED \
            ${CHANGE[$name]} ${EXTRA:-} >> "$run/train.out" 2>&1
    fi
    for snap in "$run"/snapshots/*/; do
        local step out
        step=$(basename "$snap"); out=$run/val-$step
        [ -f "$out/report.json" ] && continue
        $PY -m morphostyle.cli eval --parts sra --split val --weights "$snap" --alphas 0.5 1 \
            --out "$out" --threads "$THREADS" ${EVAL_EXTRA:-} >> "$run/eval.out" 2>&1
    done
    echo "experiment $name: done ($run)"
}

names=("$@")
[ ${#names[@]} -gt 0 ] || names=(film base film-code2 code2)
for n in "${names[@]}"; do [ -n "${CHANGE[$n]+x}" ] || { echo "unknown experiment '$n' (one of: ${!CHANGE[*]})" >&2; exit 2; }; done
for n in "${names[@]}"; do one "$n"; done
