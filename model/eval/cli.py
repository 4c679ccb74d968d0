"""The ``morphostyle eval`` command: regenerate the evaluation report (or draw the evaluation set).

``morphostyle eval --report DIR`` loads the shipped checkpoints (``--weights``, default
``model/weights``; ``--untrained`` uses a seeded untrained generator and evaluators, for smoke
tests), runs ``evaluate.run_evaluation`` on ``model/eval_set.json`` and ``efficiency.efficiency``,
and writes ``DIR/results.md``, ``DIR/results.json`` and ``DIR/img/eval_*.png``. ``--quick`` runs the
smoke-test subset. ``--draw-set`` (re)draws the evaluation set from the cache's test split with
``--seed``. ``--references DIR --label-map FILE`` adds cross-dataset style references (any BVH rig).
``--ablation NAME=FOLDER`` (repeatable) and ``--ablations DIR`` add ablation checkpoints as rows.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from dataclasses import replace
from pathlib import Path


def _run(args: argparse.Namespace) -> int:
    import torch

    from morphostyle.errors import ConfigError
    from morphostyle.model.eval.evaluate import EVAL_SET, EvalConfig, draw_eval_set, quick_config, save_eval_set
    from morphostyle.motion.data.dataset import ClipCache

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
        raise ConfigError("nothing to do", "pass --report DIR (and/or --draw-set)")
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
    p = sub.add_parser("eval", help="evaluate the shipped model and write the report",
                       description="Run every method on the saved evaluation set and write Markdown tables, PNG "
                                   "plots and a JSON of all numbers.")
    p.add_argument("--report", help="output folder (results.md, results.json, img/eval_*.png)")
    p.add_argument("--quick", action="store_true", help="a small subset (smoke tests)")
    p.add_argument("--weights", default=None,
                   help="checkpoint folder (default model/weights)")
    p.add_argument("--untrained", action="store_true", help="seeded untrained generator and evaluators (tests)")
    p.add_argument("--set", help="evaluation set JSON (default model/eval_set.json)")
    p.add_argument("--draw-set", action="store_true", help="(re)draw the evaluation set from the test split")
    p.add_argument("--triplets", type=int, default=300, help="--draw-set: number of triplets (default 300)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lco-steps", type=int, help="training steps of each leave-content-out classifier B")
    p.add_argument("--judge-cache", metavar="DIR",
                   help="where the trained leave-content-out judges are kept (default .cache/eval-judges; '' = "
                        "retrain every time); they retrain identically from their seed")
    p.add_argument("--ablation", action="append", metavar="NAME=FOLDER",
                   help="add an ablation checkpoint folder as a row (style + presets; the backbone and "
                        "alignment model come from --weights when the folder has none)")
    p.add_argument("--ablations", metavar="DIR", action="append",
                   help="add every sub-folder of DIR holding a style.safetensors as an ablation row, named "
                        "after the sub-folder (repeatable; e.g. model/weights/ablations, model/weights/sweeps)")
    p.add_argument("--references", help="folder of BVH style references (cross-dataset)")
    p.add_argument("--label-map", help="JSON/TOML: BVH file name -> style label")
    p.add_argument("--cache", help="clip cache (default .cache/clips)")
    p.add_argument("--pairs", help="pair pool (default .cache/pairs)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--no-efficiency", action="store_true", help="skip the parameter/FLOP/latency section")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--command-line", help=argparse.SUPPRESS)
    p.set_defaults(func=_run)
