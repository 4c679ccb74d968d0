"""Stream mode against chunk mode on real clips (issue "Live": the stream-mode output within 5 cm of chunk mode's).

    python scripts/stream_vs_chunk.py [--weights DIR ...] [--clips 6] [--split test] [--json OUT]

For each model (the shipped weights unless ``--weights`` names folders or shipped variants): Bandai walks and
runs of the split (``--clips`` of them, spread over the list), each stylised with a rotating style preset on a
rotating body (neutral, child, tall) at alpha 0 and at the model's default, offline (``Stylizer.stylize``,
which is exactly a chunk-mode stream of the clip) and through one in-process stream-mode pipeline of the
worker (``scripts/feet_report.stream_clip``: 3-frame windows of positions) at each (hop, lookahead) and each
stream-mode window length (``--stream-windows``, feature rows a stream window spans; 196 by default). Reported:
the mean joint distance of the two outputs after subtracting each frame's root (root-aligned; the root paths
differ by construction: each stream window integrates its own root velocities), in cm, mean over the clips, and
the jitter (mean joint acceleration, mm/frame^2) of the stream output beside the offline output's.
``morphostyle bench`` measures the same on its synthetic walk. Prints a Markdown table; ``--json`` writes it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from feet_report import BODIES, stream_clip  # noqa: E402

from morphostyle.canonical import CHUNK  # noqa: E402
from morphostyle.model.infer.stylizer import Stylizer  # noqa: E402
from morphostyle.paths import cache_dir  # noqa: E402
from morphostyle.runtime.bench import jitter, root_aligned_distance  # noqa: E402

COMBOS = ((4, 0), (4, 2), (10, 0), (10, 10))


def jitter_mm(p: np.ndarray) -> float:
    """``bench.jitter`` in mm per frame^2 (20 fps)."""
    return jitter(p) * 1000


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", nargs="*", default=[None], help="checkpoint folders or variants (default: shipped)")
    ap.add_argument("--clips", type=int, default=6, help="walk/run clips")
    ap.add_argument("--split", default="test", choices=("train", "val", "test"))
    ap.add_argument("--cache", default=str(cache_dir("clips")))
    ap.add_argument("--json", default=None, help="also write the rows here")
    ap.add_argument("--stream-windows", type=int, nargs="*", default=[CHUNK],
                    help=f"stream-mode window lengths in feature rows to try (default {CHUNK})")
    ap.add_argument("--combos", nargs="*", default=None,
                    help="hop/lookahead pairs, e.g. 2/0 4/2 (default: " + " ".join(f"{h}/{k}" for h, k in COMBOS) + ")")
    args = ap.parse_args(argv)
    try:
        combos = tuple(tuple(int(x) for x in c.split("/")) for c in args.combos) if args.combos else COMBOS
        assert all(len(c) == 2 and c[0] >= 1 and c[1] >= 0 for c in combos)
    except (ValueError, AssertionError):
        ap.error("--combos takes hop/lookahead pairs such as 4/2 (hop >= 1, lookahead >= 0)")
    if any(not (c[0] + c[1] <= w <= CHUNK) for c in combos for w in args.stream_windows):
        ap.error(f"each --stream-windows length must be at least hop + lookahead and at most {CHUNK}")
    import torch

    from morphostyle.motion.data.dataset import ClipCache

    torch.set_num_threads(1)
    cache = ClipCache(Path(args.cache))
    gait = [c for c in cache.split(args.split)
            if c["dataset"].startswith("bandai") and c["content"].split("-")[0] in ("walk", "run")]
    if not gait:
        print(f"no Bandai walk or run clips in the {args.split} split of {args.cache}", file=sys.stderr)
        return 2
    picks = gait[:: max(1, len(gait) // args.clips)][: args.clips]
    rows = []
    for w in args.weights:
        st = Stylizer.load(w) if w else Stylizer.load()
        presets = sorted(st.presets)
        for alpha in (0.0, st.default_alpha):
            dist = {(c, sw): [] for c in combos for sw in args.stream_windows}
            jit = {(c, sw): [] for c in combos for sw in args.stream_windows}
            jit_off = []
            for i, clip in enumerate(picks):
                pos = cache.load(clip["clip_id"])["joints"].astype(np.float64)  # (T, 22, 3) at 20 fps
                style, body = presets[(3 * i) % len(presets)], BODIES[i % len(BODIES)]
                off = st.stylize(pos, style, body, alpha).joints
                jit_off.append(jitter_mm(off))
                for (hop, look), sw in dist:
                    s = stream_clip(st, pos, style, body, alpha, hop=hop, look=look, stream_window=sw)["positions"]
                    dist[((hop, look), sw)].append(100 * root_aligned_distance(s, off))
                    jit[((hop, look), sw)].append(jitter_mm(s))
            for ((hop, look), sw), d in dist.items():
                rows.append({"weights": w or "shipped", "alpha": alpha, "hop": hop, "lookahead": look, "window": sw,
                             "clips": len(d), "root_aligned_cm_mean": round(float(np.mean(d)), 2),
                             "root_aligned_cm_max": round(float(np.max(d)), 2),
                             "jitter_mm": round(float(np.mean(jit[((hop, look), sw)])), 2),
                             "jitter_chunk_mm": round(float(np.mean(jit_off)), 2)})
    print("| weights | alpha | hop / lookahead | window | root-aligned distance to chunk mode: mean / max over clips "
          "| jitter, stream / chunk (mm/frame^2) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['weights']} | {r['alpha']:g} | {r['hop']} / {r['lookahead']} | {r['window']} | "
              f"{r['root_aligned_cm_mean']:.1f} / {r['root_aligned_cm_max']:.1f} cm ({r['clips']} clips) | "
              f"{r['jitter_mm']:.1f} / {r['jitter_chunk_mm']:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
