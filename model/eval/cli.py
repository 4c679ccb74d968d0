"""The ``morphostyle eval`` command: the evaluation report, the parts checks, or the evaluation set.

* ``morphostyle eval --report DIR`` (the full report) loads the shipped checkpoints (``--weights``,
  default ``model/weights``; ``--untrained`` uses a seeded untrained generator and evaluators, for smoke
  tests), runs ``evaluate.run_evaluation`` on ``model/eval/eval_set.json`` and ``efficiency.efficiency``,
  and writes ``DIR/results.md``, ``DIR/results.json`` and ``DIR/img/eval_*.png``. ``--quick`` runs the
  smoke-test subset. ``--references DIR --label-map FILE`` adds cross-dataset style references (any BVH
  rig). ``--ablation NAME=FOLDER`` (repeatable) and ``--ablations DIR`` add ablation checkpoints as rows.
* ``morphostyle eval --parts [backbone aux sra bvh]`` (no part named: all four) measures the model's parts
  from ``--weights`` on ``--split`` (default test; val compares training runs) and writes
  ``--out``/report.json (default ``runs/report``): ``parts.run_parts``.
* ``--draw-set`` (re)draws the evaluation set from the cache's test split with ``--seed``.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace
from pathlib import Path

PART_CHOICES = ("backbone", "aux", "sra", "bvh", "general", "lodo")  # = parts.PARTS (--help imports no torch)
DEFAULT_PARTS = PART_CHOICES[:5]  # no part named: these (lodo needs weights trained without a dataset)
PART_ONLY = ("split", "alphas", "out", "data", "lodo_dataset")  # options that only --parts reads
REPORT_ONLY = ("report", "draw_set", "quick", "untrained", "ablation", "ablations", "references", "label_map",
               "set", "lco_steps", "judge_cache")  # options that --parts does not read


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def _run_parts(args: argparse.Namespace) -> int:
    import torch

    from morphostyle.model.checkpoint import WEIGHTS_DIR
    from morphostyle.model.eval.parts import run_parts
    from morphostyle.model.train.common import DEFAULT_CACHE, DEFAULT_PAIRS
    from morphostyle.model.train.data import PairPool
    from morphostyle.motion.data.dataset import ClipCache
    from morphostyle.paths import data_root, runs_dir

    torch.set_num_threads(2 if args.threads is None else args.threads)
    out = Path(args.out) if args.out else runs_dir("report")
    run_parts(args.parts or list(DEFAULT_PARTS), Path(args.weights or WEIGHTS_DIR),
              ClipCache(args.cache or DEFAULT_CACHE), PairPool(args.pairs or DEFAULT_PAIRS),
              Path(args.data) if args.data else data_root(), out, args.split or "test",
              tuple(args.alphas) if args.alphas else (0.0, 0.5, 1.0), args.lodo_dataset or "bandai-1",
              args.alphas[0] if args.alphas else None)
    return 0


def _run(args: argparse.Namespace) -> int:
    from morphostyle.errors import ConfigError

    if args.parts is not None:
        given = [_option(k) for k in REPORT_ONLY if getattr(args, k) not in (None, False, [])]
        if given:
            raise ConfigError(f"--parts does not take {', '.join(given)}",
                              "run the parts and the report as two commands")
        return _run_parts(args)
    given = [_option(k) for k in PART_ONLY if getattr(args, k) is not None]
    if given:
        raise ConfigError(f"only --parts takes {', '.join(given)}", "e.g. morphostyle eval --parts sra --split val")

    import torch

    from morphostyle.model.eval.evalset import EVAL_SET, EvalConfig, draw_eval_set, quick_config, save_eval_set
    from morphostyle.motion.data.dataset import ClipCache

    args.threads = 1 if args.threads is None else args.threads
    torch.set_num_threads(max(1, args.threads))
    cfg = EvalConfig(set_path=args.set or str(EVAL_SET), threads=args.threads, progress=not args.no_progress,
                     seed=args.seed, **({"cache": args.cache} if args.cache else {}),
                     **({"pairs": args.pairs} if args.pairs else {}))
    if args.draw_set:
        path = save_eval_set(draw_eval_set(ClipCache(cfg.cache), args.triplets, args.seed), cfg.set_path)
        print(f"wrote {path}")
        if not args.report:
            return 0
    if not args.report:
        raise ConfigError("nothing to do", "pass --report DIR (and/or --draw-set), or --parts")
    if args.quick:
        cfg = quick_config(cfg)
    if args.lco_steps is not None:
        cfg = replace(cfg, lco_steps=args.lco_steps)
    if args.judge_cache is not None:
        cfg = replace(cfg, judge_cache=args.judge_cache)
    if bool(args.references) != bool(args.label_map):
        raise ConfigError("--references and --label-map go together")
    if args.references:
        cfg = replace(cfg, references=args.references, label_map=args.label_map)
    pairs = [a.split("=", 1) for a in args.ablation or []]
    if any(len(p) != 2 or not p[0] or not Path(p[1]).is_dir() for p in pairs):
        raise ConfigError("--ablation takes NAME=FOLDER with an existing checkpoint folder")
    for root in map(Path, args.ablations or []):
        found = sorted(d for d in root.iterdir() if (d / "style.safetensors").is_file()) if root.is_dir() else []
        if not found:
            raise ConfigError(f"--ablations {root}: no sub-folder with a style.safetensors",
                              "train them with 'bash scripts/train_ablations.sh'")
        pairs += [[d.name, str(d)] for d in found if d.name not in {p[0] for p in pairs}]
    if pairs:
        cfg = replace(cfg, ablations=tuple((n, f) for n, f in pairs))
    from morphostyle.model.eval.efficiency import efficiency
    from morphostyle.model.eval.evaluate import run_evaluation
    from morphostyle.model.eval.report import write_report
    from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig

    sconf = StylizerConfig(device="cpu")
    if args.weights is None:
        from morphostyle.model.checkpoint import WEIGHTS_DIR

        args.weights = str(WEIGHTS_DIR)
    st = Stylizer.untrained(config=sconf) if args.untrained else Stylizer.load(args.weights, sconf)
    cfg = replace(cfg, alpha=st.default_alpha)  # the main row runs at the strength a user gets by default
    results = run_evaluation(st, cfg, args.weights, args.untrained)
    results["checkpoint"] = {"id": st.checkpoint_id, "style": {}}
    if not args.untrained:
        from morphostyle.model.checkpoint import read_checkpoint

        ck = read_checkpoint(Path(args.weights) / "style.safetensors")
        results["checkpoint"]["style"] = {"steps": ck.extra.get("steps"), "code_revision": ck.code_revision,
                                          "created": ck.metadata.get("created"), "config": ck.config.name}
    eff = None
    if not args.no_efficiency:
        cache = ClipCache(cfg.cache)
        long = sorted((c for c in cache.split("test") if c["frames"] > 200 and c.get("style")),
                      key=lambda c: c["clip_id"])
        content, ref = long[0], long[-1]
        eff = efficiency(st, cache.load(content["clip_id"])["features"], cache.load(ref["clip_id"])["features"],
                         ref["captions"][0], repeats=5 if args.quick else 30)
    command = "morphostyle eval " + " ".join(shlex.quote(a) for a in sys.argv[2:]) if args.command_line is None \
        else args.command_line
    path = write_report(results, eff, Path(args.report), command)
    print(f"wrote {path}")
    return 0


def register(sub) -> None:
    """Add ``morphostyle eval`` to the top-level command's sub-parsers."""
    p = sub.add_parser("eval", help="evaluate the model: the full report, or checks of its parts",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Evaluate MorphoStyle, in one of two modes:\n"
                                   "  --report DIR       the full report: every method on the saved evaluation set,\n"
                                   "                     Markdown tables, PNG plots and a JSON of all numbers\n"
                                   "  --parts [PART ...] checks of the model's parts (backbone, aux, sra, bvh) from a\n"
                                   "                     checkpoint folder on one split, written to OUT/report.json\n"
                                   "(--draw-set redraws the evaluation set, alone or before --report.)",
                       epilog="examples:\n"
                              "  morphostyle eval --report docs --ablations model/weights/v1/ablations "
                              "--ablations model/weights/v1/sweeps --threads 1\n"
                              "  morphostyle eval --parts                # all four parts on the test split\n"
                              "  morphostyle eval --parts sra --split val --weights runs/exp-base/snapshots/400 "
                              "--alphas 0.5 1 --out runs/exp-base/val-400")
    p.add_argument("--weights", default=None, metavar="DIR",
                   help="checkpoint folder (default model/weights; with --parts, a folder holding only a run's "
                        "style branch and presets takes the rest from model/weights)")
    p.add_argument("--cache", metavar="DIR", help="clip cache (default .cache/clips)")
    p.add_argument("--pairs", metavar="DIR", help="pair pool (default .cache/pairs)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default 1; 2 with --parts)")
    g = p.add_argument_group("the full report")
    g.add_argument("--report", metavar="DIR", help="output folder (results.md, results.json, img/eval_*.png)")
    g.add_argument("--quick", action="store_true", help="a small subset (smoke tests)")
    g.add_argument("--untrained", action="store_true", help="seeded untrained generator and evaluators (tests)")
    g.add_argument("--set", metavar="FILE", help="evaluation set JSON (default model/eval/eval_set.json)")
    g.add_argument("--draw-set", action="store_true", help="(re)draw the evaluation set from the test split")
    g.add_argument("--triplets", type=int, default=300, help="--draw-set: number of triplets (default 300)")
    g.add_argument("--seed", type=int, default=0,
                   help="seed of --draw-set, the judges and the analysis (default 0)")
    g.add_argument("--lco-steps", type=int, help="training steps of each leave-content-out classifier B")
    g.add_argument("--judge-cache", metavar="DIR",
                   help="where the trained leave-content-out judges are kept (default .cache/eval-judges; '' = "
                        "retrain every time); they retrain identically from their seed")
    g.add_argument("--ablation", action="append", metavar="NAME=FOLDER",
                   help="add an ablation checkpoint folder as a row (style + presets; the backbone and "
                        "alignment model come from --weights when the folder has none)")
    g.add_argument("--ablations", metavar="DIR", action="append",
                   help="add every sub-folder of DIR holding a style.safetensors as an ablation row, named "
                        "after the sub-folder (repeatable; e.g. model/weights/v1/ablations, model/weights/v1/sweeps)")
    g.add_argument("--references", metavar="DIR", help="folder of BVH style references (cross-dataset)")
    g.add_argument("--label-map", metavar="FILE", help="JSON/TOML: BVH file name -> style label")
    g.add_argument("--no-efficiency", action="store_true", help="skip the parameter/FLOP/latency section")
    g.add_argument("--no-progress", action="store_true", help="no progress bars")
    g.add_argument("--command-line", help=argparse.SUPPRESS)
    g = p.add_argument_group("the parts checks")
    g.add_argument("--parts", nargs="*", choices=PART_CHOICES, metavar="PART",
                   help="run these checks instead of the report: backbone (reconstruction, bones, codebook), aux "
                        "(alignment and classifier accuracies), sra (classifier B's requested-style rate and "
                        "content accuracy per alpha), bvh (a stylised test walk written as BVH and read back), "
                        "general (CMU contents with every preset; nearest preset of test references per dataset), "
                        "lodo (leave-dataset-out: --weights holds a style branch and B trained with "
                        "--exclude-dataset); none named = the first five")
    g.add_argument("--split", choices=("train", "val", "test"),
                   help="split of the backbone/aux/sra parts (default test; val compares runs, keeping test for "
                        "the report)")
    g.add_argument("--alphas", nargs="+", type=float, metavar="ALPHA",
                   help="sra: alphas (default 0 0.5 1); lodo: the first one (default the branch's own)")
    g.add_argument("--lodo-dataset", dest="lodo_dataset", metavar="DATASET",
                   help="lodo: the dataset left out in training (default bandai-1)")
    g.add_argument("--out", metavar="DIR", help="folder of report.json (and bvh/) (default runs/report)")
    g.add_argument("--data", metavar="DIR", help="bvh: the motion data root (default: morphostyle's data root)")
    p.set_defaults(func=_run)
