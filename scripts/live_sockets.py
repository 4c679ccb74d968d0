"""Live streams through a real worker at several (hop, lookahead, stream window), side by side (issue "Live").

    python scripts/live_sockets.py [--streams 10] [--seconds 10] [--combos 4/2/64 4/2/196 2/0/64] [--json OUT]

Each combo is ``hop/lookahead/window`` (window: the worker's ``--stream-window``, feature rows). For each, one
run of ``runtime.bench.sockets`` (``--streams`` stream-mode streams of a 30 fps synthetic walk, sent at the
performer's rate in windows of ``--source-window`` source frames to a worker in this process over loopback
sockets; the naive worker is not run): socket latency and the all-in latency a 60 Hz paced client sees
(from the wall-clock send of a source frame to the play-out of its output frame), and whether every frame of
every stream arrived in order. With ``--process`` the worker is ``morphostyle serve --threads 1
--stream-window W`` in its own process (as deployed: it does not share this process's interpreter lock with
the clients), one per combo. Combos run one after the other, in the order given; repeat a combo to see the
run-to-run spread. Prints a Markdown table; ``--json`` writes the rows.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shlex
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--streams", type=int, default=10, help="concurrent live streams (default 10)")
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of motion per stream (default 10)")
    ap.add_argument("--combos", nargs="*", default=["4/2/196", "4/2/64", "2/0/64"],
                    help="hop/lookahead/window triples (default: 4/2/196 4/2/64 2/0/64)")
    ap.add_argument("--source-window", type=int, default=1, help="source frames per window message (default 1)")
    ap.add_argument("--weights", default=None, help="checkpoint folder (default: the shipped weights)")
    ap.add_argument("--json", default=None, help="also write the rows here")
    ap.add_argument("--process", action="store_true", help="run each worker as its own morphostyle serve process")
    ap.add_argument("--playout-delays-ms", type=float, nargs="*", default=[],
                    help="also the all-in latency with these initial delays of the paced client (same arrivals)")
    ap.add_argument("--workers", type=int, default=1, help="with --process: a broker in front of this many serve "
                                                               "processes (default 1: the serve process alone)")
    ap.add_argument("--serve-args", default="", help="extra arguments of morphostyle serve with --process, "
                                                     "e.g. '--batch-budget-ms 40'")
    args = ap.parse_args(argv)
    try:
        combos = [tuple(int(x) for x in c.split("/")) for c in args.combos]
        assert all(len(c) == 3 and c[0] >= 1 and c[1] >= 0 and 8 <= c[2] <= 196 for c in combos)
    except (ValueError, AssertionError):
        ap.error("--combos takes hop/lookahead/window triples such as 4/2/64 (hop >= 1, window in [8, 196])")
    if not 1 <= args.streams <= 64 or not 1.0 <= args.seconds <= 600 or not 1 <= args.source_window <= 30:
        ap.error("--streams in [1, 64], --seconds in [1, 600], --source-window in [1, 30]")
    import torch

    from morphostyle.runtime.bench import BenchConfig, BenchReport, _stylizer, sockets
    from morphostyle.runtime.cluster_bench import free_port, start_process, stop_processes

    torch.set_num_threads(1)
    st = _stylizer("cpu", args.weights)
    rows = []
    print("| hop / lookahead | window | socket p50 / p99 | all-in p50 / p99 | algorithmic | frames intact |")
    print("| --- | --- | --- | --- | --- | --- |")
    for hop, look, win in combos:
        report = BenchReport()
        procs, endpoint = [], None
        stack = contextlib.ExitStack()
        if args.process and args.workers > 1:
            from morphostyle.runtime.cluster_bench import cluster

            cl = stack.enter_context(cluster(args.workers, untrained=False, serve_args=tuple(
                ["--stream-window", str(win)] + (["--weights", args.weights] if args.weights else [])
                + shlex.split(args.serve_args))))
            endpoint = cl.broker["endpoint"]  # (its processes stop when the stack closes)
        elif args.process:
            serve = ["serve", "--bind", f"tcp://127.0.0.1:{free_port()}", "--no-pub", "--threads", "1",
                     "--stream-window", str(win)] + (["--weights", args.weights] if args.weights else [])
            serve += shlex.split(args.serve_args)
            proc, line = start_process(serve)
            procs, endpoint = [proc], line["endpoint"]
        try:
            got = sockets(st, report, BenchConfig(streams=args.streams, seconds=args.seconds), "stream", hop, look,
                          "live", args.source_window, stream_window=win, naive=False, endpoint=endpoint,
                          playout_delays=tuple(d / 1000.0 for d in args.playout_delays_ms))
        finally:
            stop_processes(procs)
            stack.close()
        row = {"hop": hop, "lookahead": look, "window": win, "streams": args.streams, "seconds": args.seconds,
               "serve_args": args.serve_args if args.process else None,
               "worker": (f"broker + {args.workers} serve processes" if args.process and args.workers > 1 else
                          "own process" if args.process else "thread of this process"),
               **{k: round(got[k], 1) for k in ("socket_p50_ms", "socket_p99_ms", "allin_p50_ms", "allin_p99_ms")},
               "algorithmic_ms": (hop + look) * 50, "intact": got["intact"],
               "playout_delays": {f"{d:g} ms": f"p50 {p50:.0f} ms, p99 {p99:.0f} ms"
                                  for d, (p50, p99) in got["allin_by_delay_ms"].items()},
               "parts_ms": {k: [round(p50, 1), round(p99, 1)] for k, (p50, p99) in got["parts_ms"].items()},
               "allin_extrapolating_ms": [round(x, 1) for x in got.get("allin_extrapolating_ms", ())],
               "shown_jitter_mm": [round(x, 2) for x in got.get("shown_jitter_mm", ())]}
        intact = row["intact"]
        rows.append(row)
        print(f"| {hop} / {look} | {win} | {row['socket_p50_ms']:.0f} / {row['socket_p99_ms']:.0f} ms | "
              f"{row['allin_p50_ms']:.0f} / {row['allin_p99_ms']:.0f} ms | {row['algorithmic_ms']} ms | {intact} |"
              + "".join(f" initial delay {k}: {v} |" for k, v in row["playout_delays"].items()), flush=True)
        if row["allin_extrapolating_ms"]:
            (e50, e99), (j0, j1) = row["allin_extrapolating_ms"], row["shown_jitter_mm"]
            print(f"    a client predicting 50 ms ahead (same arrivals): all-in {e50:.0f} / {e99:.0f} ms; what it "
                  f"shows jitters {j1:.2f} mm/sample^2 (interpolating: {j0:.2f})", flush=True)
        print("    socket latency in parts, p50 / p99: " + ", ".join(
            f"{k} {a:.0f} / {b:.0f} ms" for k, (a, b) in row["parts_ms"].items()), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
