"""``morphostyle bench --workers N``: a broker in front of N worker processes, measured beside one worker.

Everything here runs real processes on loopback: ``morphostyle serve`` workers (one torch thread each)
and a ``morphostyle broker`` in front of them.

* ``capacity``: chunk-mode streams of a 30 fps walk pushed through an endpoint as fast as it answers
  (each stream keeps at most ``lead`` source frames unanswered, so the worker's budgets are never
  hit); capacity = seconds of motion served per wall-clock second, i.e. the number of 30 fps streams
  the endpoint serves in real time. Measured on one worker directly and on the broker in front of N
  workers, in the same run; the ratio is the scale-out.
* ``broker_overhead``: request/reply round trips straight to a worker and through the broker.
* ``failover``: streams through the broker, one worker killed with SIGKILL half-way; every stream
  must give every output frame exactly once, in order, and the lost streams' longest gap between
  frames is reported (the client re-opens them itself, ``protocol/resume.py``).
"""

from __future__ import annotations

import platform
import subprocess
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from morphostyle.protocol import messages as m


@dataclass(frozen=True)
class ClusterBenchConfig:
    workers: int = 2  # worker processes behind the broker
    streams: int = 16  # concurrent streams of the capacity run
    seconds: float = 30.0  # seconds of 30 fps motion per stream
    window: int = 30  # source frames per window
    lead: int = 400  # source frames a stream may have unanswered (flow control)
    round_trips: int = 2000  # of the broker-overhead measurement
    failover_streams: int = 10
    untrained: bool = False  # the untrained model (same compute; for tests)
    live_hop: int = 2  # the live capacity runs: stream mode at this hop and lookahead (the deployed live setting)
    live_lookahead: int = 0
    quick: bool = False  # a short run (tests)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_process(args: list[str]):
    """``python -m morphostyle ARGS`` (serve, broker) as a child process -> (Popen, its first JSON line)."""
    import json
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "morphostyle", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    return proc, json.loads(proc.stdout.readline())


def stop_processes(procs: list) -> None:
    """Terminate child processes, killing any that has not ended 15 s later."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()


@dataclass
class Cluster:
    workers: list[dict]  # each worker's "listening" line (endpoint, pub)
    broker: dict  # the broker's
    procs: list  # worker processes, then the broker's


@contextmanager
def cluster(workers: int = 2, *, untrained: bool = True, timeout: float = 60.0, serve_args: tuple[str, ...] = ()):
    """``workers`` single-threaded ``morphostyle serve`` processes (with ``serve_args``) and a broker in front
    of them."""
    procs: list = []

    def start(args: list[str]) -> dict:
        proc, info = start_process(args)
        procs.append(proc)
        if info.get("event") != "listening":
            raise RuntimeError(f"morphostyle {args[0]} did not start: {info}")
        return info

    try:
        model = ["--untrained"] if untrained else []
        infos = [start(["serve", *model, "--threads", "1", "--device", "cpu", "--bind",
                        f"tcp://127.0.0.1:{free_port()}", "--pub", f"tcp://127.0.0.1:{free_port()}", *serve_args])
                 for _ in range(workers)]
        broker = start(["broker", "--bind", f"tcp://127.0.0.1:{free_port()}", "--pub",
                        f"tcp://127.0.0.1:{free_port()}", "--connect-timeout", str(timeout),
                        *[a for w in infos for a in ("--worker", w["endpoint"])]])
        yield Cluster(infos, broker, procs)
    finally:
        stop_processes(procs)


# ---------------------------------------------------------------------------------------------- capacity


def push_streams(endpoint: str, streams: int, seconds: float, *, window: int = 30, lead: int = 400,
                 fps: float = 30.0, tag: str = "cap", kill=None, stream: tuple[int, int] | None = None) -> dict:
    """``streams`` chunk-mode streams (``stream`` = (hop, lookahead): stream-mode ones) of ``seconds`` of a
    ``fps`` walk sent through ``endpoint`` as fast as it answers (at most ``lead`` source frames unanswered per
    stream). ``kill``: (source frame, callable) called once when every stream has sent that many frames (the
    failover run).

    Returns wall seconds, each stream's output frame indices and arrival times, and the kill time."""
    from morphostyle.protocol.client import Client
    from morphostyle.runtime.synth import synthetic_walk

    frames = int(seconds * fps)
    sids = [f"{tag}{i}-{time.monotonic_ns()}" for i in range(streams)]
    walks = [synthetic_walk(frames, fps=fps, phase0=0.1 * i).astype(np.float32) for i in range(streams)]
    sent = dict.fromkeys(sids, 0)  # source frames sent
    answered = dict.fromkeys(sids, -1)  # the last source frame an output frame answered
    index: dict[str, list[np.ndarray]] = {s: [] for s in sids}
    arrivals: dict[str, list[float]] = {s: [] for s in sids}
    closed: set[str] = set()
    killed_at = None

    def take(msg: m.Message | None) -> None:
        if isinstance(msg, m.Frames):
            index[msg.stream].append(msg.frame_index)
            arrivals[msg.stream].append(time.monotonic())
            answered[msg.stream] = max(answered[msg.stream], int(msg.source_frame[-1]))
        elif isinstance(msg, m.Closed):
            closed.add(msg.stream)
        elif isinstance(msg, m.Error):
            raise RuntimeError(f"stream {msg.stream}: {msg.code}: {msg.message}")

    with Client(endpoint, timeout=60) as c:
        mode = {} if stream is None else {"mode": "stream", "hop": stream[0], "lookahead": stream[1]}
        for sid in sids:
            c.open_stream(sid, fps=fps, style="proud", target="tall", **mode)
        t0 = time.monotonic()
        while any(v < frames for v in sent.values()):
            progressed = False
            for sid, walk in zip(sids, walks, strict=True):
                if sent[sid] < frames and sent[sid] - answered[sid] <= lead:
                    c.send_window(sid, positions=walk[sent[sid] : sent[sid] + window])
                    sent[sid] = min(sent[sid] + window, frames)
                    progressed = True
            if kill is not None and killed_at is None and min(sent.values()) >= kill[0]:
                kill[1]()
                killed_at = time.monotonic()
            take(c.recv(0.0 if progressed else 0.05))
            while (msg := c.recv(0.0)) is not None:
                take(msg)
        for sid in sids:
            c.close_stream(sid)
        deadline = time.monotonic() + 120
        while len(closed) < streams and time.monotonic() < deadline:
            take(c.recv(1.0))
        wall = time.monotonic() - t0
        resumed = c.resumes
    return {"wall_s": wall, "resumes": resumed, "streams": streams, "motion_s": seconds, "closed": len(closed),
            "index": {s: np.concatenate(v) if v else np.zeros(0, np.int64) for s, v in index.items()},
            "arrivals": arrivals, "killed_at": killed_at, "t0": t0}


def intact(run: dict) -> bool:
    """Every stream closed with output frames 0..N-1, each once, in order, and N the same for all."""
    lengths = {len(ix) for ix in run["index"].values()}
    return run["closed"] == run["streams"] and len(lengths) == 1 and lengths.pop() > 0 and \
        all(np.array_equal(ix, np.arange(len(ix))) for ix in run["index"].values())


def capacity(endpoint: str, cfg: ClusterBenchConfig, stream: tuple[int, int] | None = None) -> dict:
    window, lead = cfg.window, cfg.lead
    if stream is not None:  # a model window every hop: keep the connection's windows in flight within its budget
        # (64 by default): a job's worth of source frames a message, about 40 windows in flight over all streams
        window = max(1, int(round(stream[0] * 1.5)))
        lead = max(window, int(40 * stream[0] * 1.5 / cfg.streams))
    run = push_streams(endpoint, cfg.streams, cfg.seconds, window=window, lead=lead, stream=stream)
    return {"streams_real_time": cfg.streams * cfg.seconds / run["wall_s"], "wall_s": run["wall_s"],
            "intact": intact(run)}


# ---------------------------------------------------------------------------------------------- failover


def failover(cl: Cluster, streams: int = 10, seconds: float = 20.0, window: int = 30, lead: int = 400) -> dict:
    """``streams`` streams through the broker; worker 0 killed (SIGKILL) once every stream has sent
    half its motion. Whether every stream still gave each output frame once and in order, and how
    long after the kill the slowest stream had its next frame (``resume_s``; the longest gap between
    two frames of any stream before the kill is given beside it)."""
    frames = int(seconds * 30.0)
    run = push_streams(cl.broker["endpoint"], streams, seconds, window=window, lead=lead, tag="fo",
                       kill=(frames // 2, cl.procs[0].kill))
    k = run["killed_at"]
    resume, before_gap = [], [0.0]
    for times in run["arrivals"].values():
        after = [t for t in times if t > k]
        before = [t for t in times if t <= k]
        resume.append(after[0] - k if after else float("inf"))
        if len(before) > 1:
            before_gap.append(float(np.diff(before).max()))
    lengths = sorted({len(ix) for ix in run["index"].values()})
    return {"streams": streams, "intact": intact(run), "frames_per_stream": lengths, "closed": run["closed"],
            "client_resumes": run["resumes"],
            "resume_s": round(float(max(resume)), 3), "longest_gap_before_kill_s": round(max(before_gap), 3)}


# ---------------------------------------------------------------------------------------------- overhead


def round_trips(endpoint: str, n: int, streams: int = 0, kind: str = "heartbeat") -> np.ndarray:
    """Seconds of ``n`` request/reply round trips on one connection to ``endpoint`` (a worker or a
    broker): ``heartbeat`` (with a msg_id, no stream: a broker sends it to every worker the connection
    uses) or ``stats`` (of the connection's first stream: a broker sends it to that stream's worker).
    ``streams`` chunk-mode streams are opened first (through a broker they land on the least loaded
    workers) and closed at the end; the first 5% of the round trips are a warm-up, not returned."""
    from morphostyle.protocol.client import Client

    warm = max(n // 20, 1)
    out = np.empty(n, np.float64)  # (n,) seconds
    with Client(endpoint, timeout=30, resume=False, linger_ms=1000) as c:
        sids = [f"rt{i}-{time.monotonic_ns()}" for i in range(streams)]
        for sid in sids:
            c.open_stream(sid)
        for i in range(-warm, n):
            t0 = time.perf_counter()
            if kind == "stats":
                c.stats(sids[0])
            else:
                c.request(m.Heartbeat(msg_id=c.msg_id()), m.Heartbeat)
            if i >= 0:
                out[i] = time.perf_counter() - t0
        for sid in sids:
            c.close_stream(sid, flush=False)
    return out


def broker_overhead(worker: str, broker: str, n: int = 2000) -> dict:
    """p50 / p99 of round trips direct to ``worker`` and through ``broker`` (which fronts it and others),
    milliseconds, for three cases: a heartbeat on a connection with no stream (one worker), a stream's
    stats (routed to the stream's worker), and a heartbeat of a connection whose two streams sit on two
    workers (fanned out to both, one answer back). Blocks of direct and brokered runs alternate, so that
    a load change on the machine hits both."""
    cases = (("heartbeat, no stream", "heartbeat", 0), ("stats of a stream", "stats", 1),
             ("heartbeat, streams on 2 workers", "heartbeat", 2))
    rows = {}
    for label, kind, streams in cases:
        direct, via = [], []
        for _ in range(2):
            direct.append(round_trips(worker, n // 2, streams, kind))
            via.append(round_trips(broker, n // 2, streams, kind))
        d, b = np.concatenate(direct) * 1e3, np.concatenate(via) * 1e3  # (n,) ms
        rows[label] = {"direct_p50_ms": round(float(np.percentile(d, 50)), 3),
                       "direct_p99_ms": round(float(np.percentile(d, 99)), 3),
                       "broker_p50_ms": round(float(np.percentile(b, 50)), 3),
                       "broker_p99_ms": round(float(np.percentile(b, 99)), 3),
                       "overhead_p50_ms": round(float(np.percentile(b, 50) - np.percentile(d, 50)), 3)}
    return {"round_trips": n, "machine": f"{platform.machine()}, {platform.python_version()}", "cases": rows}


def run_cluster_bench(cfg: ClusterBenchConfig = ClusterBenchConfig()) -> dict:
    """One worker alone, then the broker in front of ``cfg.workers`` (all fresh processes, same run):
    capacity of each and their ratio, the broker's overhead per message, and a failover run."""
    secs = 6.0 if cfg.quick else cfg.seconds
    run_cfg = ClusterBenchConfig(**{**cfg.__dict__, "seconds": secs})
    with cluster(cfg.workers, untrained=cfg.untrained) as cl:
        one = capacity(cl.workers[0]["endpoint"], run_cfg)  # the first worker alone, the others idle
        many = capacity(cl.broker["endpoint"], run_cfg)
        live = (cfg.live_hop, cfg.live_lookahead)
        live_one = capacity(cl.workers[0]["endpoint"], run_cfg, stream=live)
        live_many = capacity(cl.broker["endpoint"], run_cfg, stream=live)
        overhead = broker_overhead(cl.workers[0]["endpoint"], cl.broker["endpoint"],
                                   200 if cfg.quick else cfg.round_trips)
    with cluster(cfg.workers, untrained=cfg.untrained) as cl:
        fo = failover(cl, streams=cfg.failover_streams, seconds=8.0 if cfg.quick else 20.0)
    ratio = many["streams_real_time"] / one["streams_real_time"]
    return {"workers": cfg.workers, "streams": cfg.streams, "motion_s": secs,
            "machine": f"{platform.machine()}, {platform.python_version()}",
            "model": "untrained small" if cfg.untrained else "shipped",
            "one_worker": one, "broker": many, "scale_out": round(ratio, 3),
            "live": {"hop": cfg.live_hop, "lookahead": cfg.live_lookahead, "one_worker": live_one,
                     "broker": live_many},
            "broker_overhead": overhead, "failover": fo,
            "ok": one["intact"] and many["intact"] and fo["intact"] and live_one["intact"] and live_many["intact"]}


def table(r: dict) -> str:
    """The cluster bench as a markdown table."""
    rows = [("30 fps chunk-mode streams in real time, 1 worker", f"{r['one_worker']['streams_real_time']:.1f}"),
            (f"... broker + {r['workers']} workers", f"{r['broker']['streams_real_time']:.1f}"),
            ("scale-out (ratio)", f"{r['scale_out']:.2f}x")]
    if "live" in r:
        lv = r["live"]
        rows += [(f"30 fps live streams (stream mode, hop {lv['hop']}, lookahead {lv['lookahead']}) in real time, "
                  "1 worker", f"{lv['one_worker']['streams_real_time']:.1f}"),
                 (f"... broker + {r['workers']} workers", f"{lv['broker']['streams_real_time']:.1f}")]
    for label, row in r["broker_overhead"]["cases"].items():
        rows.append((f"round trip {label}: direct / broker p50, p99 (ms)",
                     f"{row['direct_p50_ms']:.2f} / {row['broker_p50_ms']:.2f}, "
                     f"{row['direct_p99_ms']:.2f} / {row['broker_p99_ms']:.2f}"))
    fo = r["failover"]
    rows.append((f"failover: worker killed under {fo['streams']} streams",
                 f"intact {fo['intact']}; next frame of every stream {fo['resume_s']:.2f} s after the kill "
                 f"(longest gap before it {fo['longest_gap_before_kill_s']:.2f} s)"))
    return "\n".join(["| measurement | value |", "|---|---|", *[f"| {a} | {b} |" for a, b in rows]])
