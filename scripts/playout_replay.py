"""What a paced client shows of real motion: interpolating only, against predicting one frame period ahead.

    python scripts/playout_replay.py [--clips 12] [--split test] [--jitter-ms 20] [--json OUT]

Real test clips from the clip cache (``morphostyle data build``; 20 fps joint positions, the worker's output rate)
are cut into hop-2 frames messages (two frames every 0.1 s, as the live setting sends them) that arrive after
a seeded random latency (uniform in [0, ``--jitter-ms``], plus one late message in 50 by a further 0-60 ms), and
each stream is replayed through ``protocol.playout.Playout`` at 60 Hz twice: as shipped (``extrapolate_s`` 0)
and predicting 50 ms ahead. Printed per client: the latency from a frame's arrival to its play-out (median and
99th percentile over every frame of every clip), the mean acceleration of what it shows (root-relative joints,
mm per sample^2: smoothness; the 60 Hz interpolation of the clip itself is the floor), the largest prediction
error faded out (cm) and the samples that found the buffer dry. No model runs: the clips stand in for a stream's
output.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clips", type=int, default=12, help="clips (default 12: the longest of the split)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--jitter-ms", type=float, default=20.0, help="arrival jitter, uniform (default 20 ms)")
    ap.add_argument("--cache", default=None, help="clip cache (default .cache/clips)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if not 1 <= args.clips <= 500 or not 0 <= args.jitter_ms <= 500:
        ap.error("--clips in [1, 500], --jitter-ms in [0, 500]")
    from morphostyle.errors import DataError
    from morphostyle.motion.data.dataset import ClipCache
    from morphostyle.paths import cache_dir
    from morphostyle.protocol import messages as m
    from morphostyle.protocol.playout import Playout, PlayoutConfig
    from morphostyle.runtime.bench import shown_jitter

    try:
        cache = ClipCache(args.cache or cache_dir("clips"))
    except (OSError, DataError) as e:
        raise SystemExit(f"playout_replay: no clip cache ({e}); build it: morphostyle data build") from None
    clips = sorted(cache.split(args.split), key=lambda c: -int(c.get("frames", 0)))[: args.clips]
    rng = np.random.default_rng(0)
    rot = np.zeros((2, 22, 4), np.float32)
    rot[..., 0] = 1.0
    res = {}
    for name, ex in (("interpolating", 0.0), ("predicting 50 ms", 0.05)):
        waits, jit, corr, dry, floor = [], [], 0.0, 0, []
        rng = np.random.default_rng(0)  # the same arrivals for both clients
        for c in clips:
            j = cache.load(c["clip_id"])["joints"].astype(np.float64)  # (T, 22, 3)
            n = len(j) - len(j) % 2
            arrivals = []
            for k in range(0, n, 2):
                late = rng.uniform(0, 0.06) if rng.uniform() < 0.02 else 0.0
                at = 0.1 * (k // 2 + 1) + rng.uniform(0, args.jitter_ms / 1000.0) + late
                idx = np.arange(k, k + 2)
                arrivals.append((at, m.Frames(stream="s", frame_index=idx, source_frame=idx,
                                              positions=j[k:k + 2].astype(np.float32), rotations=rot,
                                              root=j[k:k + 2, 0].astype(np.float32), heading=np.zeros(2, np.float32),
                                              timings={}, final=k + 2 >= n)))
            arrivals.sort(key=lambda a: a[0])  # a late message may arrive after the next one
            pl = Playout(PlayoutConfig(rate=60.0, delay_s=0.1 - ex, extrapolate_s=ex))
            t, a, nxt, shown, arrived = 0.0, 0, 0, [], {}
            while not pl.done(t) and t < arrivals[-1][0] + 5:
                while a < len(arrivals) and arrivals[a][0] <= t:
                    pl.push(arrivals[a][1], arrivals[a][0])
                    for f in arrivals[a][1].frame_index:
                        arrived[int(f)] = arrivals[a][0]
                    a += 1
                pose = pl.sample(t)
                if pose is not None:
                    shown.append(pose.positions)
                    while nxt <= min(pose.frame, pose.newest) + 1e-9 and nxt < n:
                        if nxt in arrived:
                            waits.append(t - arrived[nxt])
                        nxt += 1
                t += 1 / 60
            jit.append(shown_jitter(shown))
            floor.append(shown_jitter(list(np.repeat(j[:n], 3, axis=0)[: len(shown)])))  # the clip at 60 Hz, held
            corr = max(corr, pl.correction)
            dry += pl.underruns
        w = np.asarray(waits) * 1e3
        res[name] = {"wait_p50_ms": round(float(np.median(w)), 1),
                     "wait_p99_ms": round(float(np.percentile(w, 99)), 1),
                     "shown_jitter_mm": round(float(np.mean(jit)), 3), "largest_correction_cm": round(corr * 100, 2),
                     "held_jitter_mm": round(float(np.mean(floor)), 3), "dry_samples": dry, "clips": len(clips)}
    print("| client | arrival -> play-out p50 / p99 | shown jitter (mm/sample^2) | largest correction | dry samples |")
    print("| --- | --- | --- | --- | --- |")
    for k, r in res.items():
        print(f"| {k} | {r['wait_p50_ms']:.0f} / {r['wait_p99_ms']:.0f} ms | {r['shown_jitter_mm']:.2f} | "
              f"{r['largest_correction_cm']:.1f} cm | {r['dry_samples']} |")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
