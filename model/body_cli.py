"""``morphostyle body ...``: presets, describe, from-text, fit-skeleton, build-model, picture.

Subcommands: ``presets`` (table of the named bodies with their measurements), ``describe BODY``
(text for a preset name or six comma-separated beta values), ``from-text "..."`` (text -> beta,
via ``model/text2shape.py``; imports torch and the sentence encoder inside the handler),
``fit-skeleton FILE.bvh`` (beta fitted to a BVH rest skeleton, residual per bone),
``build-model`` (rebuild ``assets/shape_model.npz`` from Anny; needs the body extra) and
``picture`` (PNG of the presets' skeletons side by side). Heavy imports stay in the handlers.
Output units: centimetres and kilograms.
"""

from __future__ import annotations

import argparse


def _body_arg(text: str):
    from morphostyle.errors import ConfigError
    from morphostyle.motion.body.presets import as_beta, preset

    if "," in text:
        try:
            return as_beta([float(x) for x in text.split(",")])
        except ValueError as err:
            raise ConfigError(f"cannot read {text!r} as six numbers", hint="e.g. 0.5,0.8,0.5,0.5,0.4,0.5") from err
    return preset(text)


def _summary(beta) -> str:
    from morphostyle.motion.body.presets import BETA_NAMES
    from morphostyle.motion.body.shape_model import measurements_for

    m = measurements_for(beta)
    vals = ", ".join(f"{n}={v:.3f}" for n, v in zip(BETA_NAMES, beta, strict=True))
    meas = (f"height {m['height'] * 100:.1f} cm, chest {m['chest'] * 100:.1f}, waist {m['waist'] * 100:.1f}, "
            f"hip {m['hip'] * 100:.1f}, arm {m['arm_length'] * 100:.1f}, leg {m['leg_length'] * 100:.1f} cm, "
            f"mass {m['mass']:.1f} kg")
    return f"beta: {vals}\n{meas}"


def cmd_presets(args: argparse.Namespace) -> int:
    from morphostyle.motion.body.presets import PRESETS, age_to_years
    from morphostyle.motion.body.shape_model import measurements_for

    print(f"{'name':8s} {'height':>7s} {'mass':>6s} {'chest':>6s} {'waist':>6s} {'hip':>6s} {'age':>4s}  description")
    for p in PRESETS.values():
        m = measurements_for(p.array)
        print(f"{p.name:8s} {m['height'] * 100:6.1f}c {m['mass']:5.1f}k {m['chest'] * 100:6.1f} "
              f"{m['waist'] * 100:6.1f} {m['hip'] * 100:6.1f} {float(age_to_years(p.beta[1])):4.0f}  {p.description}")
    return 0


def cmd_describe(args: argparse.Namespace) -> int:
    from morphostyle.motion.body.describe import describe, describe_all

    beta = _body_arg(args.body)
    if args.all:
        print("\n".join(describe_all(beta)))
    else:
        print(describe(beta, kind="qualitative"))
        print(describe(beta, template=args.template))
    return 0


def cmd_from_text(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from morphostyle.model.text2shape import text_to_shape

    res = text_to_shape(args.text)
    for msg in res.messages:
        print(f"note: {msg}")
    print(_summary(res.beta))
    return 0


def cmd_fit_skeleton(args: argparse.Namespace) -> int:
    from morphostyle.motion.body.shape_fit import fit_bvh

    fit = fit_bvh(args.file, rig=args.rig)
    print(f"{'bone':30s} {'given':>7s} {'fitted':>7s} {'resid':>7s}  (cm)")
    for name, g, f, r in fit.table():
        print(f"{name:30s} {g:7.1f} {f:7.1f} {r:+7.1f}")
    print(f"rms residual {fit.rms * 100:.2f} cm")
    print(_summary(fit.beta))
    return 0


def cmd_build_model(args: argparse.Namespace) -> int:
    from pathlib import Path

    from morphostyle.motion.body.shape_build import DEFAULT_OUT, build

    build(Path(args.out) if args.out else DEFAULT_OUT)
    return 0


def cmd_picture(args: argparse.Namespace) -> int:
    from morphostyle.motion.body.picture import presets_picture

    print(presets_picture(args.out))
    return 0


def register(subparsers) -> None:
    body = subparsers.add_parser("body", help="body shapes: presets, descriptions, text/skeleton to shape")
    sub = body.add_subparsers(dest="body_command", metavar="BODY_COMMAND")
    p = sub.add_parser("presets", help="table of the named bodies")
    p.set_defaults(func=cmd_presets)
    p = sub.add_parser("describe", help="describe a body (preset name or 6 comma-separated beta values)")
    p.add_argument("body")
    p.add_argument("--template", type=int, default=0, help="measurement template index")
    p.add_argument("--all", action="store_true", help="every template")
    p.set_defaults(func=cmd_describe)
    p = sub.add_parser("from-text", help='text to shape, e.g. "a 190 cm tall heavy man"')
    p.add_argument("text")
    p.set_defaults(func=cmd_from_text)
    p = sub.add_parser("fit-skeleton", help="fit beta to a BVH's rest skeleton (file or zip::member)")
    p.add_argument("file")
    p.add_argument("--rig", default=None, help="joint map (built-in name or .toml); detected if absent")
    p.set_defaults(func=cmd_fit_skeleton)
    p = sub.add_parser("build-model", help="rebuild the shape model from Anny (needs the body extra)")
    p.add_argument("--out", default=None)
    p.set_defaults(func=cmd_build_model)
    p = sub.add_parser("picture", help="PNG of the presets' skeletons")
    p.add_argument("--out", default="docs/img/body_presets.png")
    p.set_defaults(func=cmd_picture)
    body.set_defaults(func=lambda a: (body.print_help(), 2)[1])
