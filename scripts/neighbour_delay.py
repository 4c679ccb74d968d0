"""How much a hostile client within the protocol delays another connection's frames (issue "One client
cannot hurt another", bar: at most 50 ms).

A real worker process (``morphostyle serve``, shipped weights) serves one *healthy* connection: a live
stream (stream mode, hop 4, lookahead 2) sending 3-frame windows of a synthetic walk at 30 fps. Each
frames message's latency is its arrival time minus the send time of the window that completed it. The
healthy stream runs alone first, then beside each hostile client in turn, every hostile one a process of
its own with its own connection:

- ``flood``: 16 streams (the per-connection cap) in chunk mode, 196-frame windows sent as fast as the
  socket takes them, refusals (``overloaded``) ignored and the replies read;
- ``slow``: stream after stream opened with a 4,096-frame reference and a caption (the slow-request path),
  then closed;
- ``malformed``: the fuzzer's bad messages (``runtime/fuzz.py``) as fast as the socket takes them;
- ``stalled``: 16 chunk-mode streams fed at full rate by a client that never reads a reply.

The healthy stream also runs alone just before each hostile phase; "added" is against all those alone
phases together (the machine's own noise). Prints a table and writes JSON:

    python scripts/neighbour_delay.py --out docs/neighbour_delay.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time

import numpy as np

from morphostyle.runtime.cluster_bench import free_port

KINDS = ("flood", "slow", "malformed", "stalled")


def hostile(kind: str, endpoint: str, stop_at: float, report, nice: int = 0) -> None:
    """One hostile client until the wall-clock time ``stop_at`` (runs in a process of its own); puts
    {"sent": messages, "frames": output frames it got, "errors": refusals it got} on ``report``."""
    import zmq

    from morphostyle.protocol import messages as m
    from morphostyle.protocol.client import Client, ClientError

    os.nice(nice)
    from morphostyle.runtime.fuzz import malformed_messages
    from morphostyle.runtime.synth import synthetic_walk

    walk = synthetic_walk(196 * 40, fps=30.0)
    if kind == "malformed":
        ctx = zmq.Context.instance()
        sock = ctx.socket(zmq.DEALER)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.SNDHWM, 1000)
        sock.connect(endpoint)
        gen = malformed_messages(seed=3)
        sent = got = 0
        while time.time() < stop_at:
            try:
                sock.send_multipart(next(gen), zmq.NOBLOCK)
                sent += 1
            except zmq.Again:
                time.sleep(0.001)
            while sock.poll(0):
                sock.recv_multipart()
                got += 1
        sock.close()
        report.put({"sent": sent, "frames": 0, "errors": got})
        return
    c = Client(endpoint, timeout=60, resume=False)
    if kind == "slow":
        ref = synthetic_walk(4096, fps=30.0, phase0=0.7)
        i = errors = 0
        while time.time() < stop_at:
            i += 1
            try:
                c.open_stream(f"slow{i}", fps=30.0, caption=f"walks proudly, take {i}",
                              style=m.Style(kind="reference", positions=ref + 0.001 * i, fps=30.0))
                c.close_stream(f"slow{i}", flush=False)
            except ClientError:
                errors += 1
            c.drain()
            c.inbox.clear()
        c.close()
        report.put({"sent": 2 * i, "frames": 0, "errors": errors})
        return
    n = c.welcome.limits.max_streams_per_client
    sids = [f"h{i}" for i in range(n)]
    for sid in sids:
        c.open_stream(sid, fps=30.0, style="proud")
    nxt = dict.fromkeys(sids, 0)
    sent: dict[int, tuple[str, int]] = {}  # seq -> (stream, first_frame)
    count = {"sent": 0, "frames": 0, "errors": 0}
    while time.time() < stop_at:
        for sid in sids:
            f = nxt[sid] % (len(walk) - 196)
            w = c.send_window(sid, first_frame=nxt[sid], positions=walk[f:f + 196])
            sent[w.seq] = (sid, nxt[sid])
            nxt[sid] += 196
            count["sent"] += 1
        if kind == "flood":
            c.drain()
            for msg in c.inbox:  # a refused window is not consumed: send the same frames again
                count["frames"] += len(msg.frame_index) if isinstance(msg, m.Frames) else 0
                count["errors"] += isinstance(msg, m.Error)
                if isinstance(msg, m.Error) and msg.code == "overloaded" and msg.offending_seq in sent:
                    sid, first = sent[msg.offending_seq]
                    nxt[sid] = min(nxt[sid], first)
            c.inbox.clear()
            if len(sent) > 8192:  # refusals answer recent windows only
                sent = dict(list(sent.items())[-4096:])
        time.sleep(0.001)
    c.sock.setsockopt(zmq.LINGER, 0)  # a stalled client leaves without flushing
    c.close()
    report.put(count)


def healthy(endpoint: str, seconds: float) -> np.ndarray:
    """(N, 5) seconds of one live stream's frames messages over ``seconds``: latency, then its parts (waiting
    in the worker, the model batch, finishing and sending, transit to the client)."""
    from morphostyle.protocol import messages as m
    from morphostyle.protocol.client import Client
    from morphostyle.runtime.synth import synthetic_walk

    fps, window = 30.0, 3
    frames = int(seconds * fps)
    walk = synthetic_walk(frames + 3, fps=fps, phase0=0.3)
    c = Client(endpoint, timeout=60, resume=False)
    sid = f"live{time.time_ns()}"
    c.open_stream(sid, fps=fps, style="proud", mode="stream", hop=4, lookahead=2)
    sends: list[float] = []
    lat: list[list[float]] = []  # per frames message: total, waiting, batch, finishing, transit (s)

    def take(msg) -> None:
        if isinstance(msg, m.Frames) and msg.stream == sid:
            now, t = time.time(), msg.timings
            k = int(np.searchsorted(sends, t["recv"], side="right")) - 1
            lat.append([now - sends[max(k, 0)], t["start"] - t["recv"], t["end"] - t["start"], t["send"] - t["end"],
                        now - t["send"]])

    t0 = time.time()
    for i in range(0, frames, window):
        due = t0 + (i + window - 1) / fps
        while (left := due - time.time()) > 0:  # read replies while waiting for the next send
            if (msg := c.recv(left)) is not None:
                take(msg)
        sends.append(time.time())
        c.send_window(sid, positions=walk[i:i + window])
    c.close_stream(sid)
    end = time.time() + 30
    while time.time() < end:
        msg = c.recv(1.0)
        if msg is None:
            continue
        if isinstance(msg, m.Closed) and msg.stream == sid:
            break
        take(msg)
    c.close()
    return np.array(lat[5:]).reshape(-1, 5)  # the first messages carry the stream's warm-up


def summary(lat: np.ndarray) -> dict:
    """p50 / p99 / worst latency (ms) and the parts of the worst message."""
    total = lat[:, 0]
    worst = lat[int(np.argmax(total))] * 1e3
    return {"n": int(len(lat)), "p50_ms": float(np.percentile(total, 50) * 1e3),
            "p99_ms": float(np.percentile(total, 99) * 1e3), "max_ms": float(total.max() * 1e3),
            "worst_parts_ms": dict(zip(("wait", "batch", "finish", "transit"), np.round(worst[1:], 1).tolist(),
                                       strict=True))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds per phase (default 30)")
    ap.add_argument("--kinds", nargs="*", default=list(KINDS), choices=KINDS, help="hostile clients to try")
    ap.add_argument("--weights", default=None, help="weights folder (default: the shipped ones)")
    ap.add_argument("--out", default=None, help="also write the results here (JSON)")
    ap.add_argument("--hostile-nice", type=int, default=0,
                    help="CPU priority of the hostile client's process (19: it takes what the worker leaves, as a "
                         "client on another machine would; 0: it competes for this machine's cores)")
    ap.add_argument("--serve-args", default="", help="extra arguments of morphostyle serve, e.g. '--batch-budget-ms 0'")
    args = ap.parse_args()
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    cmd = [sys.executable, "-m", "morphostyle.cli", "serve", "--bind", endpoint, "--no-pub"]
    if args.weights:
        cmd += ["--weights", args.weights]
    cmd += args.serve_args.split()
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    worker = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results: dict[str, dict] = {}
    try:
        healthy(endpoint, 5.0)  # warm-up: the first stream pays the worker's start and caches
        ctx = mp.get_context("spawn")
        alone: list[np.ndarray] = []
        for kind in args.kinds:
            alone.append(healthy(endpoint, args.seconds))  # the machine's own noise, just before
            report = ctx.Queue()
            proc = ctx.Process(target=hostile, args=(kind, endpoint, time.time() + args.seconds + 8.0, report,
                                                     args.hostile_nice))
            proc.start()
            time.sleep(6.0)  # the hostile client's process starts and reaches full rate
            lat = healthy(endpoint, args.seconds)
            proc.join(60)
            if proc.is_alive():
                proc.kill()
            results[kind] = {**summary(lat), "alone_before": summary(alone[-1]),
                             "hostile": report.get(timeout=10) if not report.empty() else None}
            print(f"{kind}: {results[kind]}", file=sys.stderr, flush=True)
            time.sleep(2.0)
        results["alone"] = summary(np.concatenate(alone))
    finally:
        worker.terminate()
        try:
            worker.wait(30)
        except subprocess.TimeoutExpired:
            worker.kill()
    base = results["alone"]
    print("| beside | frames msgs | p50 | p99 | worst | alone just before: p99 / worst | added p99 | added worst |"
          " hostile: sent / frames got / errors |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for kind in ["alone", *args.kinds]:
        r = results[kind]
        b = r.get("alone_before", base)
        h = r.get("hostile") or {}
        print(f"| {kind} | {r['n']} | {r['p50_ms']:.0f} ms | {r['p99_ms']:.0f} ms | {r['max_ms']:.0f} ms | "
              f"{b['p99_ms']:.0f} / {b['max_ms']:.0f} ms | {r['p99_ms'] - base['p99_ms']:+.0f} ms | "
              f"{r['max_ms'] - base['max_ms']:+.0f} ms | "
              f"{h.get('sent', '')} / {h.get('frames', '')} / {h.get('errors', '')} |")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"seconds": args.seconds, "serve": cmd[3:], "hostile_nice": args.hostile_nice,
                       "results": results}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
