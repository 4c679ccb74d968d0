"""The ``morphostyle`` command: one argparse parser whose subcommands live next to their code.

Each entry of ``COMMAND_MODULES`` is a module with ``register(subparsers)``, which adds its
subcommand(s) and sets ``func`` to a handler taking the parsed namespace and returning an exit
code. Modules keep heavy imports (torch, zmq, moderngl) inside their handlers so that
``morphostyle --help`` stays fast. Only subcommands that work are registered.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from morphostyle import __version__
from morphostyle.errors import MorphoStyleError

COMMAND_MODULES: list[str] = [
    "morphostyle.motion.data.cli",
    "morphostyle.model.body_cli",
    "morphostyle.viewer.cli",
    "morphostyle.model.train.cli",
    "morphostyle.model.infer.cli",
    "morphostyle.model.infer.onnx_export",
    "morphostyle.runtime.cli",
    "morphostyle.model.eval.cli",
    "morphostyle.demo",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="morphostyle",
        description="MorphoStyle: real-time motion style transfer with morphology control.",
    )
    parser.add_argument("--version", action="version", version=f"morphostyle {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except MorphoStyleError as err:
        print(f"morphostyle: error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("morphostyle: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
