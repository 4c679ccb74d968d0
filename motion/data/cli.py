"""``morphostyle data``: build the clip cache from the real datasets and summarise it."""

from __future__ import annotations

import argparse
from pathlib import Path

from morphostyle.motion.output import add_output_options, check_output, write_motion
from morphostyle.paths import cache_dir, data_root

DEFAULT_ROOT = str(data_root())  # $MORPHOSTYLE_DATA, else ../shared/data beside the checkout
DEFAULT_CACHE = str(cache_dir("clips"))  # $MORPHOSTYLE_CACHE/clips, else <checkout>/.cache/clips


def register(sub: argparse._SubParsersAction) -> None:
    data = sub.add_parser("data", help="build and inspect the clip cache of the real datasets",
                          description="Build and inspect the cache of real clips (canonical joints, "
                                      "263 HumanML3D features, labels, captions, splits).")
    dsub = data.add_subparsers(dest="data_command", metavar="ACTION")
    build = dsub.add_parser(
        "build", help="convert every clip of the data folder into the cache (incremental)",
        description="Read the Bandai Namco and CMU archives in place, convert every BVH to canonical "
                    "22-joint motion at 20 fps and HumanML3D features, assign deterministic splits by take "
                    "and compute Mean/Std on the train split. Unchanged clips are not converted again.",
    )
    build.add_argument("--root", default=DEFAULT_ROOT, help=f"the shared data folder (default {DEFAULT_ROOT})")
    build.add_argument("--out", default=DEFAULT_CACHE, help=f"cache folder to write (default {DEFAULT_CACHE})")
    build.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    build.add_argument("--limit", type=int, default=None, metavar="N",
                       help="only the first N clips of each dataset (quick smoke builds)")
    build.add_argument("--quiet", action="store_true", help="no progress bar")
    build.set_defaults(func=_build)
    info = dsub.add_parser("info", help="print counts per split, content and style of a cache")
    info.add_argument("cache", nargs="?", default=DEFAULT_CACHE, help=f"cache folder (default {DEFAULT_CACHE})")
    info.set_defaults(func=_info)
    conv = dsub.add_parser(
        "convert", help="convert one BVH (any rig) to canonical 22-joint motion (.npz or .bvh)",
        description="Read a BVH file (or 'archive.zip::member.bvh'), map its rig onto the 22 canonical joints "
                    "(detected, or --rig NAME|map.toml), resample to 20 fps and write canonical motion: .npz with "
                    "joints (T, 22, 3) and features (T-1, 263), or .bvh on the canonical skeleton.",
    )
    conv.add_argument("source", help="a .bvh path or archive.zip::member.bvh")
    conv.add_argument("-o", "--out", required=True, help="output .npz or .bvh")
    conv.add_argument("--rig", default=None, help="bandai | cc_base | cmu | mixamo | path to a .toml/.json map")
    conv.add_argument("--source-fps", type=float, default=None, help="override the file's frame rate")
    conv.add_argument("--units", default="auto", help="auto | m | cm | mm | in (default: detected)")
    add_output_options(conv, fps_default="20, the canonical rate")
    conv.set_defaults(func=_convert)
    labels = dsub.add_parser("labels", help="print the merged label table (Markdown)")
    labels.set_defaults(func=_labels)
    data.set_defaults(func=lambda args: (data.print_help(), 2)[1])


def _build(args: argparse.Namespace) -> int:
    from morphostyle.errors import ConfigError
    from morphostyle.motion.data.dataset import ClipCache, build_cache

    if args.jobs is not None and args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"--limit must be at least 1, got {args.limit}")
    report = build_cache(Path(args.root), Path(args.out), jobs=args.jobs, limit_per_dataset=args.limit,
                         progress=not args.quiet)
    if report.up_to_date:
        print(f"cache {report.out} is up to date ({report.total} clips); nothing to do")
    else:
        print(f"cache {report.out}: {report.converted} clip(s) converted, {report.reused} reused, "
              f"{len(report.failures)} problem(s), {report.seconds:.1f} s")
    print(ClipCache(report.out).summary())
    return 0


def _convert(args: argparse.Namespace) -> int:
    from morphostyle.errors import ConfigError
    from morphostyle.motion.convert import load_canonical, motion_stats
    from morphostyle.motion.features import extract_features

    out = check_output(args.out)
    if args.source_fps is not None and not 0 < args.source_fps <= 1000:
        raise ConfigError(f"--source-fps must be in (0, 1000], got {args.source_fps}")
    motion = load_canonical(args.source, rig=args.rig, source_fps=args.source_fps, units=args.units, rotations=True)
    feats = extract_features(motion.positions, uniform=False, place=False)
    path, frames, fps = write_motion(out, motion.rest, motion.rotations, motion.positions[:, 0], motion.fps,
                                     args.fps, args.rest, args.names, extra={"features": feats})
    stats = motion_stats(motion.positions, motion.fps)
    print(f"{motion.source}: rig {motion.rig}, {motion.source_frames} frames at {motion.source_fps:g} fps "
          f"({motion.units}) -> {frames} frames at {fps:g} fps -> {path}")
    print("  " + ", ".join(f"{k} {v:.3g}" for k, v in stats.items()))
    return 0


def _info(args: argparse.Namespace) -> int:
    from morphostyle.motion.data.dataset import ClipCache

    print(ClipCache(Path(args.cache)).summary())
    return 0


def _labels(args: argparse.Namespace) -> int:
    from morphostyle.motion.data.labels import markdown_table

    print(markdown_table())
    return 0
