#!/usr/bin/env bash
# Leave-dataset-out (issue "Style that shows", generalisation across performers): a style branch of one
# recipe and classifier B, both trained without any clip of one dataset (default bandai-1: other performers
# than bandai-2's), then `morphostyle eval --parts lodo` on that dataset's clips (contents and references of
# the styles the other datasets share). Bandai-2 is not left out by default: without it only bandai-1's
# 142 train clips would remain.
#
#   bash scripts/lodo.sh [RECIPE]                  # default film (the shipped recipe); RUN=runs/lodo-RECIPE
#   DATASET=bandai-1 STEPS=2400 THREADS=1 bash scripts/lodo.sh film-tune
#
# Resumable: a finished stage is skipped, a cut one resumes. Writes $RUN/style/, $RUN/aux/, $RUN/weights/
# (style + presets + B: what the lodo part reads) and $RUN/report/report.json.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_WAIT_POLICY=PASSIVE HF_HUB_OFFLINE=1
# shellcheck source=scripts/style_recipes.sh
source scripts/style_recipes.sh
RECIPE=${1:-film}
[ -n "${CHANGE[$RECIPE]+x}" ] || { echo "unknown recipe '$RECIPE' (one of: ${!CHANGE[*]})" >&2; exit 2; }
DATASET=${DATASET:-bandai-1} STEPS=${STEPS:-2400} THREADS=${THREADS:-1}
RUN=${RUN:-runs/lodo-$RECIPE}
PY=${PYTHON:-python}
mkdir -p "$RUN"

stage() {  # stage NAME OUT ARGS...: train unless OUT/NAME.safetensors exists, resuming a cut run
    local name=$1 file=$2 out=$3; shift 3
    [ -f "$out/$file.safetensors" ] && return 0
    local resume=""
    [ -d "$out/last" ] && resume="--resume"
    # shellcheck disable=SC2086
    $PY -m morphostyle.cli train "$name" --config small --out "$out" --threads "$THREADS" --no-progress \
        --exclude-dataset "$DATASET" $resume "$@" >> "$out.out" 2>&1
}

# shellcheck disable=SC2086
stage style style "$RUN/style" --steps "$STEPS" --val-every 600 --save-every 100 $SHIPPED ${CHANGE[$RECIPE]}
stage aux style_classifier_b "$RUN/aux" --kinds style_classifier_b
mkdir -p "$RUN/weights"
cp -f "$RUN/style/style.safetensors" "$RUN/style/presets.safetensors" "$RUN/aux/style_classifier_b.safetensors" \
    "$RUN/weights/"
ALPHA=${ALPHA:-$($PY -c "from morphostyle.model.infer.stylizer import Stylizer; print(Stylizer.load().default_alpha)")}  # the shipped default
$PY -m morphostyle.cli eval --parts lodo --lodo-dataset "$DATASET" --weights "$RUN/weights" --out "$RUN/report" --alphas "$ALPHA" \
    --threads "$THREADS" >> "$RUN/eval.out" 2>&1
echo "lodo $RECIPE without $DATASET: $RUN/report/report.json"
