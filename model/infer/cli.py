"""The ``morphostyle stylize`` command.

``morphostyle stylize content.bvh --style proud|ref.bvh --body child|"a tall heavy man" --alpha 0.5
[--caption TEXT] [--weights DIR] [--rig NAME] -o out.bvh|out.npz`` loads the shipped checkpoints
(``Stylizer.load``), converts the content (and a reference BVH) to canonical motion at 20 fps
(``motion.convert.load_canonical``), stylises it onto the body (foot locking, root following
the input by default) and writes a BVH of the target skeleton or an ``.npz`` through
``motion.output.write_motion``: at the source's frame rate unless ``--fps`` says otherwise, a
T-pose rest with Mixamo names unless ``--rest``/``--names`` say otherwise, one ``.npz`` schema
(``motion.output.NPZ_SCHEMA``; no pickle). Every bad argument (missing or
unreadable file, unknown style or body preset, alpha outside [0, 2], an output that is not .bvh/.npz
or cannot be written) ends with one ``morphostyle: error: ...`` line and exit code 1, never a
traceback.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from morphostyle.errors import ConfigError, DataError


def _check_input(path: str, what: str) -> Path:
    p = Path(path)
    if "::" not in path and not p.is_file():
        raise DataError(f"{what} {path} not found")
    return p


def _looks_like_file(style: str) -> bool:
    return style.lower().endswith(".bvh") or "::" in style or os.sep in style or Path(style).is_file()


def stylize_command(args) -> int:
    import numpy as np

    from morphostyle.motion.output import check_output

    out = check_output(args.output)
    alpha = args.alpha
    if alpha is not None and (not math.isfinite(alpha) or not 0.0 <= alpha <= 2.0):
        raise ConfigError(f"--alpha must be in [0, 2], got {alpha}")
    _check_input(args.content, "content motion")
    if _looks_like_file(args.style):
        _check_input(args.style, "style reference")

    import torch

    from morphostyle.model.checkpoint import WEIGHTS_DIR
    from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig
    from morphostyle.model.infer.windows import FinishConfig
    from morphostyle.motion.convert import load_canonical
    from morphostyle.motion.output import write_motion

    torch.set_num_threads(max(1, args.threads))
    finish = FinishConfig(root=args.root, foot_lock=not args.no_foot_lock, contacts=args.contacts,
                          still=not args.no_still)
    st = Stylizer.load(args.weights or WEIGHTS_DIR, StylizerConfig(finish=finish))
    style: str | np.ndarray = args.style
    if _looks_like_file(args.style):
        style = load_canonical(args.style, rig=args.rig).positions
    elif args.style not in st.presets:
        raise ConfigError(f"unknown style preset {args.style!r}",
                          f"use a reference .bvh or one of: {', '.join(st.presets)}")
    motion = load_canonical(args.content, rig=args.rig)
    res = st.stylize(motion.positions, style, args.body, alpha, args.caption)  # (T, 22, 3) at 20 fps in
    for msg in res.body.messages:
        print(f"body: {msg}")
    fps = args.fps if args.fps is not None else motion.source_fps  # the source's rate unless asked otherwise
    path, frames, fps = write_motion(out, res.rest, res.rotations, res.joints[:, 0], 20.0, fps, args.rest, args.names,
                                     extra={"features": res.features, "beta": res.body.beta,
                                            "alpha": np.asarray(res.alpha)})
    print(f"wrote {path}: {frames} frames at {fps:g} fps, style {args.style}, body {res.body.label}, "
          f"alpha {res.alpha:g}")
    return 0


def register(sub) -> None:
    from morphostyle.motion.output import add_output_options

    p = sub.add_parser("stylize", help="restyle a BVH clip and refit it to a body",
                       description="Stylise content motion with a style preset or reference onto a target body.")
    p.add_argument("content", help="content motion (.bvh, or archive.zip::member.bvh)")
    p.add_argument("--style", required=True, help="a style preset (e.g. proud) or a reference .bvh")
    p.add_argument("--body", default="neutral", help='a body preset (child, tall, ...) or text ("a tall heavy man")')
    p.add_argument("--alpha", type=float, default=None, help="stylisation strength in [0, 2] (default 0.5)")
    p.add_argument("--caption", default=None, help="caption of the style reference (text-guided routing)")
    p.add_argument("--rig", default=None, help="rig map of the input BVH files (default: detected)")
    p.add_argument("--weights", default=None, help="checkpoint folder (default: the shipped model/weights)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("-o", "--output", required=True, help="output .bvh or .npz (schema: motion/output.py)")
    add_output_options(p)  # --fps, --rest, --names
    p.add_argument("--root", choices=["source", "model"], default="source",
                   help="where the output root goes: 'source' follows the input's root path (default), "
                        "'model' integrates the model's root velocities")
    p.add_argument("--contacts", choices=["input", "output"], default="input",
                   help="foot contacts the foot locking reads: the input's (default; measured to slide less) or "
                        "the stylised motion's")
    p.add_argument("--no-foot-lock", action="store_true", help="no foot locking (feet may slide and float)")
    p.add_argument("--no-still", action="store_true",
                   help="no stillness filter (by default a joint the performer holds still is smoothed hard)")
    p.set_defaults(func=stylize_command)

