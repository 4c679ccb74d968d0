"""Finishing many live streams' blocks in one call against one by one, side by side (issue "Live").

    python scripts/finish_batch_bench.py [--streams 10] [--hop 4] [--repeats 2]

``--streams`` streams of a synthetic 20 fps walk, each with its own ``Finisher`` (root following a performer,
foot locking and toe levelling on, as the worker's streams), finish ``--hop``-frame blocks: once each block on
its own (``Finisher.block``, what every stream did before) and once every stream's block of a hop in one
``windows.finish_blocks`` call (what the worker does with a batch now), alternated ``--repeats`` times in one
process. Prints milliseconds per block for both and their ratio, and checks the outputs agree.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from morphostyle.model.infer import windows as W
from morphostyle.motion import features as F
from morphostyle.motion.skeleton import canonical_skeleton
from morphostyle.runtime.synth import synthetic_walk


def run(streams: int, hop: int, batched: bool, frames: int = 360) -> tuple[float, list[np.ndarray]]:
    """Milliseconds per block and each stream's finished positions."""
    sk = canonical_skeleton()
    walk = synthetic_walk(frames + 40, fps=20.0)
    feats = F.extract_features(walk)  # (frames + 39, 263)
    bodies = [sk.with_bone_lengths(sk.bone_lengths * (0.8 + 0.05 * (i % 8))) for i in range(streams)]
    fins = [W.Finisher(W.FinishConfig(root="source")) for _ in range(streams)]
    out: list[list[np.ndarray]] = [[] for _ in range(streams)]
    t = time.perf_counter()
    for a in range(0, frames, hop):
        pend = [f.prepare(feats[a : a + hop], np.broadcast_to(b.bone_lengths, (hop, 22)).copy(), b, False, walk[a:, 0])
                for f, b in zip(fins, bodies, strict=True)]
        done = W.finish_blocks(pend) if batched else [W.finish_blocks([p])[0] for p in pend]
        for i, d in enumerate(done):
            out[i].append(d.positions)
    ms = (time.perf_counter() - t) / (streams * len(range(0, frames, hop))) * 1e3
    return ms, [np.concatenate(o) for o in out]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--streams", type=int, default=10, help="streams finished together (default 10)")
    ap.add_argument("--hop", type=int, default=4, help="frames per block (default 4)")
    ap.add_argument("--repeats", type=int, default=2, help="alternated runs of each (default 2)")
    args = ap.parse_args(argv)
    if not 1 <= args.streams <= 256 or not 1 <= args.hop <= 196 or not 1 <= args.repeats <= 20:
        ap.error("--streams in [1, 256], --hop in [1, 196], --repeats in [1, 20]")
    for _ in range(args.repeats):
        one, a = run(args.streams, args.hop, False)
        many, b = run(args.streams, args.hop, True)
        diff = max(float(np.abs(x - y).max()) for x, y in zip(a, b, strict=True))
        print(f"{args.streams} streams, {args.hop}-frame blocks: one by one {one:.2f} ms/block, together "
              f"{many:.2f} ms/block ({one / many:.2f}x); outputs differ by at most {diff:.1e} m", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
