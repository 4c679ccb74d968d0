"""The ``morphostyle train`` command: build the shape-pair pool or train one stage.

``morphostyle train pairs | backbone | aux | style --config small|paper [--out runs/<name>] [--steps N]
[--resume] [--set section.key=value ...]`` parses the arguments into a ``common.TrainSettings``, applies
the ``--set`` overrides to the named configuration (``override_config``) and calls the stage's
``train_backbone`` / ``train_aux`` / ``train_style`` (run folders: ``model/train/common.py``). Every stage
also runs under ``torchrun --nproc_per_node N -m morphostyle.cli train <stage> ...`` (distributed data
parallel; ``--batch`` is then per process; see ``common.py``). Heavy
imports (torch, the stages) stay inside the handler so that ``morphostyle --help`` stays fast.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from morphostyle.paths import cache_dir

if TYPE_CHECKING:
    from morphostyle.model.config import ModelConfig
    from morphostyle.model.train.common import TrainSettings


def _settings(args) -> TrainSettings:
    from morphostyle.model.train.common import TrainSettings

    fields = TrainSettings.__dataclass_fields__
    values = {k: v for k, v in vars(args).items() if k in fields and v is not None}
    values["progress"] = not args.no_progress
    return TrainSettings(stage=args.stage, **{k: v for k, v in values.items() if k != "stage"})


def _run(args) -> int:
    import torch

    from morphostyle.model.config import get_config

    torch.set_num_threads(max(1, args.threads))
    if args.stage == "pairs":
        from morphostyle.model.train.data import PoolConfig, build_pair_pool

        build_pair_pool(args.cache, args.pairs, PoolConfig(), jobs=args.jobs, progress=not args.no_progress)
        return 0
    cfg = override_config(get_config(args.config), args.set or [])  # clear errors for bad names/keys
    s = _settings(args)
    if s.init and args.stage != "backbone":
        from morphostyle.errors import ConfigError

        raise ConfigError(f"--init applies to the backbone stage only, not to {args.stage!r}",
                          hint="drop --init; the style stage takes its backbone from --weights")
    if args.stage == "backbone":
        from morphostyle.model.train.backbone import train_backbone as fn
    elif args.stage == "aux":
        from morphostyle.model.train.aux import train_aux as fn
    else:
        from morphostyle.model.train.style import train_style as fn
    from morphostyle.model.train.common import close_distributed, exit_distributed_child

    fn(s, resume=args.resume, model_config=cfg)  # under torchrun: one process of the run (common.Dist)
    if close_distributed():  # not after an error: the other ranks may never reach the closing barrier
        exit_distributed_child(0)
    return 0


def override_config(cfg: ModelConfig, assignments: list[str]) -> ModelConfig:
    """Apply ``section.key=value`` overrides (``config.override``: values parsed as JSON, else taken as strings;
    unknown sections or keys and ill-typed values raise ``ConfigError``)."""
    from morphostyle.model.config import override

    return override(cfg, assignments)


def register(sub) -> None:
    """Add ``morphostyle train`` to the top-level command's sub-parsers."""
    p = sub.add_parser("train", help="train the backbone, the auxiliary models or the style branch",
                       description="Train one MorphoStyle stage (pairs = build the shape-pair pool first).")
    p.add_argument("stage", choices=["pairs", "backbone", "aux", "style"])
    p.add_argument("--config", default="small", help="model configuration: small | paper")
    p.add_argument("--out", help="run folder (default runs/<stage>-<config>)")
    p.add_argument("--steps", type=int, help="optimisation steps (per model for aux)")
    p.add_argument("--batch", type=int, help="batch size per process (default: the config's)")
    p.add_argument("--window", type=int, help="training window rows (default 64)")
    p.add_argument("--lr", type=float, help="peak learning rate (default: the config's)")
    p.add_argument("--warmup", type=int, help="warm-up steps (default: min(config's, steps // 10))")
    p.add_argument("--seed", type=int)
    p.add_argument("--val-every", dest="val_every", type=int)
    p.add_argument("--save-every", dest="save_every", type=int)
    p.add_argument("--log-every", dest="log_every", type=int, help="steps between log lines (default 10)")
    p.add_argument("--stop-after", dest="stop_after", type=int,
                   help="stop (after saving the resume state) once this many steps are done")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"])
    p.add_argument("--cache", default=str(cache_dir("clips")), help="clip cache (morphostyle data build)")
    p.add_argument("--pairs", default=str(cache_dir("pairs")), help="shape-pair pool (morphostyle train pairs)")
    p.add_argument("--weights", help="style stage: folder with backbone/alignment/classifier checkpoints")
    p.add_argument("--snapshot-every", dest="snapshot_every", type=int,
                   help="style stage: keep the style branch and presets every N steps in <run>/snapshots/<step>/ "
                        "(learning curves: morphostyle eval --parts sra --split val --weights <run>/snapshots/<step>)")
    p.add_argument("--init", metavar="CHECKPOINT",
                   help="backbone stage: start from this backbone.safetensors (same configuration) with a fresh "
                        "optimiser and schedule: a warm restart of a finished run")
    p.add_argument("--jobs", type=int, default=2, help="pairs: worker processes")
    p.add_argument("--exclude-dataset", dest="exclude_dataset", metavar="DATASET",
                   help="leave-dataset-out: train without any clip of this dataset (bandai-1, bandai-2, cmu)")
    p.add_argument("--kinds", help="aux: comma-separated models to train (default all: alignment, "
                                   "style_classifier_a, style_classifier_b, content_classifier)")
    p.add_argument("--resume", action="store_true", help="continue from the run folder's last state")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config value, e.g. --set loss.w_style=0.5 (repeatable; stored in the checkpoint)")
    p.set_defaults(func=_run)
