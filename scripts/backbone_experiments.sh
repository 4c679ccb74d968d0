#!/usr/bin/env bash
# Backbone experiments (issue "Style that shows", item 2: a backbone that keeps style): train a named
# backbone variant (BB_CHANGE in scripts/style_recipes.sh), measure its plain reconstruction on the
# validation split (B's own-style rate, root-relative MPJPE), then optionally train a style branch on it
# (STYLE=<a style recipe name>, e.g. film-tune-p4) and measure every snapshot on the validation split.
#
#   bash scripts/backbone_experiments.sh bb-fsq6 bb-fsq8          # backbones only
#   STYLE=film-tune-p4 bash scripts/backbone_experiments.sh bb-fsq6  # + the style branch on it
#
# Resumable: a finished stage is skipped, a cut one resumes from its last state. Writes, per variant,
# $RUNS/<name>/backbone/ (+ val-backbone/report.json), base/ (the shipped auxiliary checkpoints beside
# the new backbone: a --weights folder for the style stage) and, with STYLE, style-<STYLE>/ and
# weights-<STYLE>/ (backbone + style + presets: what `eval`, `serve` and `bench` take as --weights).
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_WAIT_POLICY=PASSIVE HF_HUB_OFFLINE=1
STEPS=${STEPS:-2400} STYLE_STEPS=${STYLE_STEPS:-2400} SNAP=${SNAP:-800} RUNS=${RUNS:-runs} THREADS=${THREADS:-2}
PY=${PYTHON:-python}
WEIGHTS=${WEIGHTS:-model/weights}

source scripts/style_recipes.sh

stage() {  # stage KIND OUT ARGS...: train unless OUT/KIND.safetensors exists, resuming a cut run
    local kind=$1 out=$2; shift 2
    [ -f "$out/$kind.safetensors" ] && return 0
    local resume=""
    [ -d "$out/last" ] && resume="--resume"
    mkdir -p "$out"
    # shellcheck disable=SC2086
    $PY -m morphostyle.cli train "$kind" --config small --out "$out" --threads "$THREADS" --no-progress $resume "$@" \
        >> "$out/train.out" 2>&1
}

one() {
    local name=$1 run=$RUNS/$1
    # shellcheck disable=SC2086
    stage backbone "$run/backbone" --steps "$STEPS" $BB_RECIPE ${BB_CHANGE[$name]}
    mkdir -p "$run/base"
    for f in alignment style_classifier_a style_classifier_b content_classifier text2shape; do
        cp -f "$WEIGHTS/$f.safetensors" "$run/base/"
    done
    cp -f "$run/backbone/backbone.safetensors" "$run/base/"
    [ -f "$run/val-backbone/report.json" ] || $PY -m morphostyle.cli eval --parts backbone --split val \
        --weights "$run/base" --out "$run/val-backbone" --threads "$THREADS" --no-progress >> "$run/eval.out" 2>&1
    echo "backbone $name: done ($run/val-backbone/report.json)"
    [ -n "${STYLE:-}" ] || return 0
    local st=$run/style-$STYLE
    # shellcheck disable=SC2086
    stage style "$st" --weights "$run/base" --steps "$STYLE_STEPS" --val-every "$SNAP" --save-every 100 \
        --snapshot-every "$SNAP" $SHIPPED ${CHANGE[$STYLE]} ${BB_CHANGE[$name]}
    mkdir -p "$run/weights-$STYLE"
    cp -f "$run/backbone/backbone.safetensors" "$st/style.safetensors" "$st/presets.safetensors" "$run/weights-$STYLE/"
    for snap in "$st"/snapshots/*/; do
        local step out
        step=$(basename "$snap"); out=$st/val-$step
        [ -f "$out/report.json" ] && continue
        cp -f "$run/backbone/backbone.safetensors" "$snap"
        $PY -m morphostyle.cli eval --parts sra --split val --weights "$snap" --alphas 0.5 1 1.25 \
            --out "$out" --threads "$THREADS" --no-progress >> "$st/eval.out" 2>&1
    done
    [ -f "$st/val-plain/report.json" ] || $PY -m morphostyle.cli eval --parts backbone --split val \
        --weights "$run/weights-$STYLE" --out "$st/val-plain" --threads "$THREADS" --no-progress >> "$st/eval.out" 2>&1
    echo "style $STYLE on $name: done ($run/weights-$STYLE)"
}

names=("$@")
[ ${#names[@]} -gt 0 ] || names=(bb-fsq6 bb-fsq8)
for n in "${names[@]}"; do [ -n "${BB_CHANGE[$n]+x}" ] || { echo "unknown backbone '$n' (one of: ${!BB_CHANGE[*]})" >&2; exit 2; }; done
[ -z "${STYLE:-}" ] || [ -n "${CHANGE[$STYLE]+x}" ] || { echo "unknown style recipe '$STYLE' (one of: ${!CHANGE[*]})" >&2; exit 2; }
for n in "${names[@]}"; do one "$n"; done
