"""What the worker's batch time budget costs in throughput (``WorkerConfig.batch_budget_s``).

A worker in the process (shipped model, 1 torch thread) gets 12 chunk-mode streams of 688 frames each, sent at
once and closed (48 model windows), with a stream-mode stream open beside them (the budget applies only then);
the time until every chunk stream is closed gives windows per second, for each budget given (milliseconds;
0 = no time bound, batches of up to ``max_batch``):

    python scripts/batch_budget_throughput.py 0 40 20 0 40 20
"""

from __future__ import annotations

import argparse
import time


def run(budget_ms: float, streams: int = 12, live: bool = True) -> tuple[int, float, float]:
    """(windows run, seconds, the loop's per-window cost estimate in ms) for one budget."""
    from morphostyle.protocol import messages as m
    from morphostyle.protocol.client import Client
    from morphostyle.runtime.bench import _stylizer
    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.log import JsonLog
    from morphostyle.runtime.synth import synthetic_walk
    from morphostyle.runtime.worker import Worker

    st = _stylizer("cpu")
    walk = synthetic_walk(196 + 164 * 3, fps=20.0)
    w = Worker(st, WorkerConfig(bind="tcp://127.0.0.1:0", pub=None, batch_budget_s=budget_ms / 1000),
               log=JsonLog.null()).run_in_thread()
    c = Client(w.endpoint, timeout=120)
    sids = [f"s{i}" for i in range(streams)]
    for s in sids:
        c.open_stream(s, fps=20.0, style="proud")
    if live:  # an open stream-mode stream (sending nothing): the budget applies
        c.open_stream("live", fps=20.0, style="proud", mode="stream", hop=4, lookahead=2)
    t = time.perf_counter()
    for s in sids:
        c.send_window(s, positions=walk)
        c.close_stream(s)
    closed = 0
    while closed < streams:
        msg = c.recv(120)
        if msg is None:
            raise SystemExit("no answer from the worker in 120 s")
        closed += isinstance(msg, m.Closed)
    dt = time.perf_counter() - t
    out = (w.windows_run, dt, w.run_cost.per_run_s * 1e3)
    c.close()
    w.stop()
    w.join()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("budgets", nargs="+", type=float, help="batch budgets in ms (0: no time bound)")
    ap.add_argument("--no-live", action="store_true",
                    help="no stream-mode stream open beside the chunk streams (then batches are max_batch anyway)")
    args = ap.parse_args()
    for b in args.budgets:
        n, dt, per = run(b, live=not args.no_live)
        print(f"budget {b:g} ms: {n} windows in {dt:.2f} s = {n / dt:.1f} windows/s "
              f"(the loop's estimate {per:.1f} ms per window)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
