"""The model's commands: ``morphostyle train ...`` (``train.py``) and ``morphostyle stylize ...``.

``morphostyle stylize content.bvh --style proud|ref.bvh --body child|"a tall heavy man" --alpha 0.5
[--caption TEXT] [--weights DIR] [--rig NAME] -o out.bvh|out.npz`` loads the shipped checkpoints
(``Stylizer.load``), converts the content (and a reference BVH) to canonical motion at 20 fps
(``motion.convert.load_canonical``), stylises it onto the body and writes a BVH of the target
skeleton (``BVH.from_skeleton`` + ``write_bvh``) or an ``.npz`` (joints, local rotations, 263
features, rest offsets and parents, beta, alpha, fps; no pickle). Every bad argument (missing or
unreadable file, unknown style or body preset, alpha outside [0, 2], an output that is not .bvh/.npz
or cannot be written) ends with one ``morphostyle: error: ...`` line and exit code 1, never a
traceback.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from morphostyle.errors import ConfigError, DataError

OUTPUT_SUFFIXES = (".bvh", ".npz")


def _check_output(path: Path) -> None:
    if path.suffix.lower() not in OUTPUT_SUFFIXES:
        raise ConfigError(f"output {path} must end in .bvh or .npz")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise DataError(f"cannot write {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (path.exists() and (path.is_dir() or not os.access(path, os.W_OK))):
        raise DataError(f"cannot write {path}: permission denied or not a file")


def _check_input(path: str, what: str) -> Path:
    p = Path(path)
    if "::" not in path and not p.is_file():
        raise DataError(f"{what} {path} not found")
    return p


def _looks_like_file(style: str) -> bool:
    return style.lower().endswith(".bvh") or "::" in style or os.sep in style or Path(style).is_file()


def stylize_command(args) -> int:
    import numpy as np

    out = Path(args.output)
    _check_output(out)
    alpha = args.alpha
    if alpha is not None and (not math.isfinite(alpha) or not 0.0 <= alpha <= 2.0):
        raise ConfigError(f"--alpha must be in [0, 2], got {alpha}")
    _check_input(args.content, "content motion")
    if _looks_like_file(args.style):
        _check_input(args.style, "style reference")

    import torch

    from morphostyle.model.checkpoint import WEIGHTS_DIR
    from morphostyle.model.infer.stylizer import Stylizer
    from morphostyle.motion.bvh import BVH, write_bvh
    from morphostyle.motion.convert import load_canonical

    torch.set_num_threads(max(1, args.threads))
    st = Stylizer.load(args.weights or WEIGHTS_DIR)
    style: str | np.ndarray = args.style
    if _looks_like_file(args.style):
        style = load_canonical(args.style, rig=args.rig).positions
    elif args.style not in st.presets:
        raise ConfigError(f"unknown style preset {args.style!r}",
                          f"use a reference .bvh or one of: {', '.join(st.presets)}")
    content = load_canonical(args.content, rig=args.rig).positions  # (T, 22, 3)
    res = st.stylize(content, style, args.body, alpha, args.caption)
    for msg in res.body.messages:
        print(f"body: {msg}")
    try:
        if out.suffix.lower() == ".bvh":
            bvh = BVH.from_skeleton(res.rest, res.rotations, res.joints[:, 0], fps=20.0)
            write_bvh(out, bvh)
        else:
            import io

            buf = io.BytesIO()
            np.savez(buf, joints=res.joints, rotations=res.rotations, features=res.features,
                     rest_offsets=res.rest.offsets, parents=np.asarray(res.rest.parents),
                     names=np.asarray(res.rest.names, dtype=str), beta=res.body.beta,
                     alpha=np.float64(res.alpha), fps=np.float64(20.0))
            out.write_bytes(buf.getvalue())
    except OSError as err:
        raise DataError(f"cannot write {out}: {err.strerror or err}") from err
    print(f"wrote {out}: {len(res.joints)} frames at 20 fps, style {args.style}, body {res.body.label}, "
          f"alpha {res.alpha:g}")
    return 0


def register(sub) -> None:
    from morphostyle.model.train import common as train

    train.register(sub)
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
    p.add_argument("-o", "--output", required=True, help="output .bvh or .npz")
    p.set_defaults(func=stylize_command)
