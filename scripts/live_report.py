"""The low-latency model beside the shipped one, in stream mode against chunk mode (issue "Live").

    python scripts/live_report.py --live runs/live/weights [--seconds 30] [--json docs/live.json]

For each model (the shipped weights, and the folder given by ``--live``, e.g. from
``scripts/train_live.sh``): the stream-mode output of a 30 s synthetic walk at several (hop, lookahead)
against the same model's chunk-mode output of the same input (mean joint distance, also root-aligned;
jitter), through the real pipelines in process (``runtime/bench.simulate``); then a 10-stream socket run in
stream mode (hop 4 with windows of 3 source frames; hop 4 and hop 2 with a window per source frame) through
a real worker, with the all-in latency a 60 Hz paced client sees
(``runtime/bench.sockets``). Prints a Markdown table and writes the rows as JSON.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from morphostyle.runtime.bench import BenchConfig, BenchReport, _stylizer, root_aligned_distance, simulate, sockets

COMBOS = ((4, 0), (4, 2), (10, 0), (10, 10))


def distances(st, seconds: float) -> list[dict]:
    _, ref = simulate(st, 1, seconds, "chunk", True, True, 0, 0)
    base = ref["positions"]  # (T, 22, 3)
    rows = []
    for hop, look in COMBOS:
        _, out = simulate(st, 1, seconds, "stream", True, True, hop, look)
        p = out["positions"]
        k = min(len(p), len(base))
        err = float(np.linalg.norm(p[:k] - base[:k], axis=-1).mean())
        rel = root_aligned_distance(p, base)
        jit = float(np.linalg.norm(np.diff(p, 2, axis=0), axis=-1).mean())
        rows.append({"hop": hop, "lookahead": look, "latency_ms": (hop + look) / 20 * 1000,
                     "vs_chunk_cm": round(err * 100, 2), "vs_chunk_root_aligned_cm": round(rel * 100, 2),
                     "jitter_mm": round(jit * 1e3, 2)})
    return rows


def table(head: list[str], rows: list[list]) -> None:
    """Print a Markdown table (and a blank line)."""
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for row in rows:
        print("| " + " | ".join(str(x) for x in row) + " |")
    print()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--live", required=True, help="the low-latency model's checkpoint folder")
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds of motion of the distance runs")
    ap.add_argument("--streams", type=int, default=10, help="streams of the socket run")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    out = {}
    for name, weights in (("shipped", None), ("live", args.live)):
        st = _stylizer("cpu", weights)
        report = BenchReport()
        for hop, look, window in ((4, 2, 3), (4, 0, 1), (2, 0, 1)):
            sockets(st, report, BenchConfig(streams=args.streams, seconds=10.0), "stream", hop, look, name, window)
        out[name] = {"checkpoint": st.checkpoint_id, "causal": st.model.cfg.backbone.padding == "causal",
                     "distances": distances(st, args.seconds), "sockets": report.rows}
    table(["model", "hop", "lookahead", "latency by construction", "vs chunk mode", "root-aligned", "jitter"],
          [[name, d["hop"], d["lookahead"], f"{d['latency_ms']:.0f} ms", f"{d['vs_chunk_cm']:.1f} cm",
            f"{d['vs_chunk_root_aligned_cm']:.1f} cm", f"{d['jitter_mm']:.2f} mm/frame^2"]
           for name, r in out.items() for d in r["distances"]])
    table(["model", "measurement", "ours", "naive", "note"],
          [[name, row["what"], f"{row['ours']:.0f} {row['unit']}", f"{row['naive']:.0f} {row['unit']}", row["note"]]
           for name, r in out.items() for row in r["sockets"]])
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
