#!/usr/bin/env bash
# Regenerate every committed page and picture that quotes the shipped model's numbers, after a new model
# ships (the brief: "when a number changes, regenerate what quotes it"). In order, with the time each took
# on a 2-core AMD EPYC: the report (docs/results.md, docs/results.json, docs/img/eval_*; about 11 min), the
# feet report (docs/feet.json; about 1 min), the README's results picture and the demo clip (about 3 min)
# and, unless NO_BENCH=1, the benchmark (docs/bench.json; about 7 min, wants an idle machine).
#
#   bash scripts/regenerate_docs.sh            # everything
#   NO_BENCH=1 bash scripts/regenerate_docs.sh # all but the benchmark
#
# The variants in model/weights/v1/ (the paper design, the frozen-decoder FiLM branch, the branch of
# 2026-12-21 on the first backbone, the ablations and sweeps) are rows of the report. Text that quotes the
# numbers (README.md, docs/model.md, docs/feet.md) is edited by hand from these outputs.
set -euo pipefail
cd "$(dirname "$0")/.."
export OMP_WAIT_POLICY=PASSIVE HF_HUB_OFFLINE=1
PY=${PYTHON:-python}
V1=model/weights/v1
ABL=(--ablations "$V1/ablations" --ablations "$V1/sweeps" --ablation "paper-design=$V1/paper-design"
     --ablation "frozen-decoder-film=$V1/film")
[ -d "$V1/film-tune" ] && ABL+=(--ablation "film-tune-v1=$V1/film-tune")
# the branch shipped before the current one (on the backbone before, fsq8-long/), and the one before that
[ -d model/weights/fsq8-long ] && ABL+=(--ablation "fsq8-long=model/weights/fsq8-long")
[ -d model/weights/fsq8-long/film-tune-p4 ] && ABL+=(--ablation "film-tune-p4=model/weights/fsq8-long/film-tune-p4")
$PY -m morphostyle.cli eval --report docs "${ABL[@]}" --no-progress
$PY scripts/feet_report.py
$PY scripts/render_results.py
$PY -m morphostyle.cli demo --headless --out docs/img/demo.gif --still docs/img/demo.png --quiet
[ "${NO_BENCH:-0}" = 1 ] || $PY -m morphostyle.cli bench --json docs/bench.json
echo "regenerated: docs/results.md, docs/feet.json, docs/img/, docs/bench.json (unless NO_BENCH=1)"
