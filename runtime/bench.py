"""``morphostyle bench``: latency and throughput of the runtime, each beside a naive baseline.

Four measurements on this machine, all with the same Stylizer (the untrained ``small`` model unless
trained weights exist: the same compute as the trained one):

1. per-chunk model latency at batch 1 and batched (10 windows in one forward pass), beside the
   naive path (one forward pass per window and the reference style re-encoded for every window);
2. the largest number of 30 fps streams served in real time, in chunk and in stream mode: N streams
   of a 30 fps walk are pushed through the real pipelines and batching in process, and N is served
   in real time when the compute takes less than the motion's duration (N is estimated from a
   first run and confirmed by a second); naive = no batching, no style cache;
3. end-to-end latency p50 / p99 through the sockets: a worker in a thread on loopback, ``streams``
   clients at their native 30 fps rate; latency = client receipt of a frames message minus the client's
   send time of the window that completed it; the run also checks that no frame was dropped or reordered;
4. chunk vs stream mode on the same input: latency by construction and the stream output's distance
   from the chunk output (mean per-joint position error) and its jitter (mean joint acceleration);
5. VMC pacing: one stream-mode stream at the performer's 30 fps through the worker's PUB socket to
   two ``morphostyle vmc`` processes with real UDP receivers (kernel receive timestamps), the paced one
   (60 Hz, ``protocol/playout.py``) beside the naive one (a bundle per frame as it arrives): the largest
   and the 99th-percentile gap between bundles, and the delay the jitter buffer adds.

``run_soak`` (``morphostyle bench --soak``) is a long run instead: many streams at their native rate,
reporting lost and reordered frames, errors, and resident memory after warm-up and at the end.
"""

from __future__ import annotations

import platform
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from morphostyle.protocol import messages as m


@dataclass(frozen=True)
class BenchConfig:
    seconds: float = 20.0  # seconds of 30 fps motion per stream in the socket run
    streams: int = 10  # concurrent streams of the socket run
    capacity_seconds: float = 10.0  # seconds of motion per stream in the capacity runs
    hop: int = 10  # stream mode
    lookahead: int = 10  # stream mode
    quick: bool = False  # a short run (tests)
    device: str = "auto"
    weights: str | None = None  # a checkpoint folder instead of the shipped weights (e.g. a live model)
    vmc_seconds: float = 60.0  # length of the VMC pacing run
    live_hop: int = 4  # stream mode of the in-process live row and the VMC pacing run (20 fps output frames per hop)
    live_lookahead: int = 2
    serve_hop: int = 2  # the live row through a worker in its own process (morphostyle serve), one source frame a
    serve_lookahead: int = 0  # window: the lowest-latency setting 10 streams keep up with here (docs/runtime.md)
    serve_workers: int = 1  # the live row's workers: 1 = one serve process; N > 1 = a broker in front of N of them


@dataclass
class BenchReport:
    rows: list[dict] = field(default_factory=list)
    ok: bool = True

    def add(self, what: str, ours: float, naive: float | None, unit: str, note: str = "") -> None:
        ratio = None if naive is None or ours == 0 else naive / ours
        if unit in ("streams",) and naive:
            ratio = ours / naive
        self.rows.append({"what": what, "ours": ours, "naive": naive, "ratio": ratio, "unit": unit, "note": note})

    def table(self) -> str:
        lines = ["| measurement | ours | naive | ratio | unit | note |", "|---|---|---|---|---|---|"]
        for r in self.rows:
            ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}x"
            lines.append(f"| {r['what']} | {_fmt(r['ours'])} | {_fmt(r['naive'])} | {ratio} | {r['unit']} | "
                         f"{r['note']} |")
        return "\n".join(lines)


def _fmt(v: object) -> str:
    return "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))


def _stylizer(device: str, weights: str | None = None):
    """The shipped model (untrained when there are no weights), or the checkpoints in ``weights``."""
    import torch

    from morphostyle.errors import DataError
    from morphostyle.model.infer.stylizer import Stylizer, StylizerConfig

    torch.set_num_threads(1)
    if weights:
        return Stylizer.load(weights, config=StylizerConfig(device=device))
    try:
        return Stylizer.load(config=StylizerConfig(device=device))
    except DataError:
        return Stylizer.untrained(config=StylizerConfig(device=device))


def _timeit(fn, reps: int) -> float:
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def chunk_latency(st, report: BenchReport, reps: int) -> None:
    from morphostyle.runtime.banks import StyleRef
    from morphostyle.runtime.synth import synthetic_walk

    feats = st.features_of(synthetic_walk(197))  # (196, 263)
    ref = st.features_of(synthetic_walk(61, phase0=1.0))
    code = st.style_code(ref)
    uncached = StyleRef("bench-naive", st, features=ref, cached=False)  # code() re-encodes the reference
    beta = st.body("tall").beta

    def ours(b: int):
        return lambda: st.stylize_windows([feats] * b, [code] * b, [beta] * b, [0.5] * b)

    def naive(b: int):
        def run():
            for _ in range(b):
                st.stylize_windows([feats], [uncached.code()], [beta], [0.5])
        return run

    for b in (1, 10):
        o, n = _timeit(ours(b), reps) / b, _timeit(naive(b), reps) / b
        report.add(f"model latency per 196-frame chunk, batch {b}", o * 1e3, n * 1e3, "ms")


def simulate(st, n: int, seconds: float, mode: str, batched: bool, cached: bool, hop: int, look: int,
             fps: float = 30.0, stream_window: int | None = None) -> tuple[float, dict[str, np.ndarray]]:
    """Compute seconds for n streams of ``seconds`` of 30 fps motion through the pipelines; the first
    stream's output positions."""
    from morphostyle.model.infer.windows import finish_blocks
    from morphostyle.protocol.messages import Source, Style, Target
    from morphostyle.runtime.banks import BodyBank, StyleBank
    from morphostyle.runtime.pipeline import Params, StreamPipeline
    from morphostyle.runtime.source import SourceConverter
    from morphostyle.runtime.synth import synthetic_walk

    frames = int(seconds * fps)
    walks = [synthetic_walk(frames, fps=fps, phase0=0.1 * i) for i in range(n)]
    styles, bodies = StyleBank(st, cache=cached), BodyBank(st)
    ref = styles.resolve(Style(kind="reference", features=st.features_of(synthetic_walk(61, phase0=1.0))))
    bid, body = bodies.resolve(Target(kind="preset", name="tall"))
    pipes = [StreamPipeline(f"s{i}", SourceConverter(Source(kind="canonical")), fps, Params(ref, bid, body, 0.5),
                            mode=mode, hop=hop if mode == "stream" else None,
                            lookahead=look if mode == "stream" else None,
                            **({"stream_window": stream_window} if stream_window else {})) for i in range(n)]
    pending: deque = deque()
    out: list = []
    max_batch = 32 if batched else 1

    def run_pending():
        while pending:
            batch = [pending.popleft() for _ in range(min(max_batch, len(pending)))]
            inputs, owners = [], []
            for j in batch:
                j.pipe.prepare(j)
                for feats, p in j.runs():
                    inputs.append((feats, p.style.code(), p.body.beta, p.alpha, j.width))
                    owners.append(j)
            outs = st.stylize_windows(*[list(x) for x in zip(*inputs, strict=True)])
            begun = [(j, j.pipe.complete_begin(j, [o for o, w in zip(outs, owners, strict=True) if w is j]))
                     for j in batch]
            done = iter(finish_blocks([p for _, p in begun if p is not None]) if batched else
                        [finish_blocks([p])[0] for _, p in begun if p is not None])  # as the worker / one by one
            for j, p in begun:
                blk = None if p is None else j.pipe.complete_end(j, next(done))
                if blk is not None and j.pipe is pipes[0]:
                    out.append(blk)

    t0 = time.perf_counter()
    for i in range(0, frames, 3):
        for p, w in zip(pipes, walks, strict=True):
            win = m.Window(stream=p.stream, first_frame=i, positions=w[i : i + 3])
            p.check(win)
            pending.extend(p.feed(win, 0.0))
        run_pending()
    for p in pipes:
        pending.extend(p.flush(0.0))
    run_pending()
    dt = time.perf_counter() - t0
    return dt, {"positions": np.concatenate([b.positions for b in out])}


def capacity(st, report: BenchReport, cfg: BenchConfig) -> None:
    secs = cfg.capacity_seconds
    for mode in ("chunk", "stream"):
        found = {}
        for batched, cached in ((True, True), (False, False)):
            n0 = 4 if cfg.quick else 10
            dt, _ = simulate(st, n0, secs, mode, batched, cached, cfg.hop, cfg.lookahead)
            n = max(int(n0 * secs / dt), 1)
            if not cfg.quick:
                while n > 1:
                    dt, _ = simulate(st, n, secs, mode, batched, cached, cfg.hop, cfg.lookahead)
                    if dt < secs:
                        break
                    n = int(n * secs / dt * 0.95)
            found[batched] = n
        note = "" if mode == "chunk" else f"hop {cfg.hop}, lookahead {cfg.lookahead}"
        report.add(f"30 fps streams in real time, {mode} mode", float(found[True]), float(found[False]), "streams",
                   note + (" (estimated)" if cfg.quick else ""))


def precision(st, report: BenchReport, cfg: BenchConfig) -> None:
    """bf16 against fp32 on the same model, one run each: chunk-mode capacity and how far the output moves
    (mean joint distance over a walk, root-aligned)."""
    import dataclasses

    from morphostyle.model.infer.stylizer import Stylizer

    bf = Stylizer(st.model, {k: v.cpu().numpy() for k, v in st.presets.items()}, st.checkpoint_id,
                  dataclasses.replace(st.config, precision="bf16"))
    secs = 6.0 if cfg.quick else 30.0
    _, a = simulate(st, 1, secs, "chunk", True, True, 0, 0)
    _, b = simulate(bf, 1, secs, "chunk", True, True, 0, 0)
    pa, pb = a["positions"], b["positions"]
    k = min(len(pa), len(pb))
    rel = float(np.linalg.norm((pa[:k] - pa[:k, :1]) - (pb[:k] - pb[:k, :1]), axis=-1).mean())
    n0 = 4 if cfg.quick else 16
    found = {}
    for name, s in (("bf16", bf), ("fp32", st), ("bf16", bf), ("fp32", st)):  # alternating, best of two
        dt, _ = simulate(s, n0, cfg.capacity_seconds, "chunk", True, True, 0, 0)
        found[name] = max(found.get(name, 0.0), n0 * cfg.capacity_seconds / dt)
    report.add("chunk-mode streams in real time, bf16 (naive column: fp32)", round(found["bf16"], 1),
               round(found["fp32"], 1), "streams", f"estimated from {n0} streams; output moves "
               f"{rel * 1000:.1f} mm root-aligned against fp32")


def live_window(st, report: BenchReport, cfg: BenchConfig) -> None:
    """The live window (``STREAM_WINDOW`` rows, the worker's default) against the full 196-row window, side by
    side: stream-mode streams at the live hop / lookahead computed in real time (naive column: 196 rows),
    best of two alternating runs, and how far each output is from chunk mode's (root-aligned)."""
    from morphostyle.canonical import CHUNK, STREAM_WINDOW

    secs = 6.0 if cfg.quick else 30.0
    _, ref = simulate(st, 1, secs, "chunk", True, True, 0, 0)
    hop, look = cfg.live_hop, cfg.live_lookahead
    n0 = 4 if cfg.quick else 10
    found: dict[int, float] = {}
    dist: dict[int, float] = {}
    for w in (STREAM_WINDOW, CHUNK, STREAM_WINDOW, CHUNK):
        dt, out = simulate(st, n0, cfg.capacity_seconds, "stream", True, True, hop, look, stream_window=w)
        found[w] = max(found.get(w, 0.0), n0 * cfg.capacity_seconds / dt)
        if w not in dist:
            _, one = simulate(st, 1, secs, "stream", True, True, hop, look, stream_window=w)
            dist[w] = root_aligned_distance(one["positions"], ref["positions"])
    report.add(f"stream-mode streams in real time, {STREAM_WINDOW}-row live window (naive column: {CHUNK} rows)",
               round(found[STREAM_WINDOW], 1), round(found[CHUNK], 1), "streams",
               f"hop {hop}, lookahead {look}, estimated from {n0} streams; vs chunk mode (root-aligned) "
               f"{dist[STREAM_WINDOW] * 100:.1f} cm ({CHUNK} rows: {dist[CHUNK] * 100:.1f} cm)")


def root_aligned_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean joint distance (m) of two outputs (T, 22, 3) over their common frames, each frame's root subtracted."""
    k = min(len(a), len(b))
    return float(np.linalg.norm((a[:k] - a[:k, :1]) - (b[:k] - b[:k, :1]), axis=-1).mean())


def jitter(p: np.ndarray) -> float:
    """Mean joint acceleration magnitude of positions (T, 22, 3), metres per frame^2."""
    return float(np.linalg.norm(np.diff(p, 2, axis=0), axis=-1).mean())


def tradeoff(st, report: BenchReport, cfg: BenchConfig) -> None:
    secs = 6.0 if cfg.quick else 30.0
    _, ref = simulate(st, 1, secs, "chunk", True, True, 0, 0)
    base = ref["positions"]
    report.add("chunk mode: latency by construction", 196 / 20 * 1000, None, "ms",
               f"jitter {jitter(base) * 1e3:.2f} mm/frame^2")
    combos = ((4, 0), (4, 2), (10, 0), (10, 10), (20, 20), (40, 40)) if not cfg.quick else ((4, 2), (10, 10))
    for hop, look in combos:
        _, out = simulate(st, 1, secs, "stream", True, True, hop, look)
        p = out["positions"]  # (T, 22, 3)
        k = min(len(p), len(base))
        err = float(np.linalg.norm(p[:k] - base[:k], axis=-1).mean())
        rel = root_aligned_distance(p, base)
        report.add(f"stream mode hop {hop} lookahead {look}: latency by construction", (hop + look) / 20 * 1000,
                   None, "ms", f"MPJPE vs chunk {err * 100:.1f} cm ({rel * 100:.1f} cm root-aligned), "
                               f"jitter {jitter(p) * 1e3:.2f} mm/frame^2")


def played_at(arrivals: list[tuple[float, m.Frames]], rate: float = 60.0,
              delay_s: float | None = None, extrapolate_s: float = 0.0,
              shown: list[np.ndarray] | None = None) -> dict[int, float]:
    """When a paced client (``protocol/playout.py`` at ``rate``, its initial delay ``delay_s`` or the default,
    predicting up to ``extrapolate_s`` past the newest frame) plays each output frame, given the times its frames
    messages arrived: the arrivals are replayed through a ``Playout`` on their own clock, sampled every 1 / rate
    s; frame f is played at the first sample that reaches it from frames that were there (a prediction standing
    in for a frame does not count as playing it). ``shown``: gets every sample's positions ((22, 3), metres)."""
    from morphostyle.protocol.playout import Playout, PlayoutConfig

    if not arrivals:
        return {}
    kw = {} if delay_s is None else {"delay_s": delay_s}
    pl = Playout(PlayoutConfig(rate=rate, extrapolate_s=extrapolate_s, **kw))
    out: dict[int, float] = {}
    t, k, nxt = arrivals[0][0], 0, 0
    last = int(arrivals[-1][1].frame_index[-1])
    end = arrivals[-1][0] + 30.0
    while t < end and nxt <= last:
        while k < len(arrivals) and arrivals[k][0] <= t:
            pl.push(arrivals[k][1], arrivals[k][0])
            k += 1
        pose = pl.sample(t)
        if pose is not None:
            while nxt <= min(pose.frame, pose.newest) + 1e-9 and nxt <= last:
                out[nxt] = t
                nxt += 1
            if shown is not None:
                shown.append(pose.positions)
        t += 1.0 / rate
    return out


def shown_jitter(shown: list[np.ndarray]) -> float:
    """Mean acceleration of what a paced client showed, root-relative (mm per sample^2): its smoothness."""
    if len(shown) < 3:
        return float("nan")
    p = np.asarray(shown)  # (S, 22, 3)
    p = p - p[:, :1]
    return float(np.linalg.norm(np.diff(p, 2, axis=0), axis=-1).mean() * 1e3)


# A frames message's socket latency, in parts (its ``timings``): waiting = from its last input's arrival to its
# batch's model run (the queue, and the features of the batch's windows), forward = the batch's model run,
# finishing = from the run's end to the send (every block of the batch is finished in one call), transit = to
# the client's receipt.
PARTS = ("waiting", "forward", "finishing", "transit")


def sockets(st, report: BenchReport, cfg: BenchConfig, mode: str, hop: int | None = None,
            look: int | None = None, label: str | None = None, window: int = 3, stream_window: int | None = None,
            naive: bool = True, endpoint: str | None = None, playout_delays: tuple[float, ...] = ()) -> dict:
    """``cfg.streams`` streams through a real worker in this process (a thread) over loopback sockets, at the
    performer's rate in windows of ``window`` source frames: socket latency and all-in latency (played by a
    60 Hz paced client); beside the naive worker unless ``naive`` is False (its column then empty).
    ``stream_window``: the worker's ``WorkerConfig.stream_window`` (default its own). ``endpoint``: a worker
    already running elsewhere (e.g. ``morphostyle serve`` in its own process) instead of one in this process;
    the naive worker is then not run. ``playout_delays``: also the all-in latency with these initial delays of the
    paced client (seconds; from the same arrivals), as rows of their own. Returns our worker's numbers (ms):
    socket and all-in p50 / p99, whether every frame arrived in order, the all-in p50 / p99 per extra delay, and
    the socket latency's ``PARTS`` (p50, p99 each)."""
    from morphostyle.protocol.client import Client
    from morphostyle.protocol.playout import PlayoutConfig
    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.log import JsonLog
    from morphostyle.runtime.synth import synthetic_walk
    from morphostyle.runtime.worker import Worker

    n = 3 if cfg.quick else cfg.streams
    secs = 4.0 if cfg.quick else (cfg.seconds if mode == "chunk" else min(cfg.seconds, 10.0))
    fps = 30.0
    hop = cfg.hop if hop is None else hop
    look = cfg.lookahead if look is None else look
    frames = int(secs * fps)
    res = {}
    extra = {} if stream_window is None else {"stream_window": stream_window}
    extra_allin: dict[float, list[float]] = {}
    extrapolated: tuple[list[float], float, float] | None = None  # (all-in s, jitter plain, jitter predicting)
    naive = naive and endpoint is None
    for name, batch, cache in (("ours", 32, True), ("naive", 1, False))[: 2 if naive else 1]:
        w = None if endpoint else Worker(st, WorkerConfig(bind="tcp://127.0.0.1:0", pub=None, max_batch=batch,
                                                          cache_styles=cache, **extra),
                                         log=JsonLog(stream=None)).run_in_thread()
        c = Client(endpoint or w.endpoint, timeout=60)
        walks = [synthetic_walk(frames, fps=fps, phase0=0.1 * i) for i in range(n)]
        refstyle = m.Style(kind="reference", positions=synthetic_walk(90, fps=30.0, phase0=1.0), fps=30.0)
        kw = {"mode": mode, "hop": hop, "lookahead": look} if mode == "stream" else {}
        for i in range(n):
            c.open_stream(f"b{i}", fps=fps, style=refstyle, target="tall", **kw)
        sends: dict[str, list[float]] = {f"b{i}": [] for i in range(n)}
        got: dict[str, list] = {f"b{i}": [] for i in range(n)}
        arrivals: dict[str, list] = {f"b{i}": [] for i in range(n)}  # (monotonic time, frames)
        lat: list[float] = []
        parts: list[tuple[float, float, float, float]] = []  # per message: (waiting, forward, finishing, transit) s
        closed = set()

        def take(msg, now, got=got, sends=sends, lat=lat, closed=closed, arrivals=arrivals, parts=parts):
            if isinstance(msg, m.Frames):
                got[msg.stream].append(msg)
                arrivals[msg.stream].append((time.monotonic(), msg))
                ts = sends[msg.stream]
                tm = msg.timings
                k = int(np.searchsorted(ts, tm["recv"], side="right")) - 1
                lat.append(now - ts[max(k, 0)])
                parts.append((tm["start"] - tm["recv"], tm["end"] - tm["start"], tm["send"] - tm["end"],
                              now - tm["send"]))
            elif isinstance(msg, m.Closed):
                closed.add(msg.stream)

        t0 = time.time()
        for i in range(0, frames, window):
            # until the next window is due, take frames as they arrive (as a paced client does; a sleep here
            # would add up to a window period to every frame's latency)
            while (delay := t0 + (i + window - 1) / fps - time.time()) > 0:
                if (msg := c.recv(delay)) is not None:
                    take(msg, time.time())
            for s in range(n):
                sends[f"b{s}"].append(time.time())
                c.send_window(f"b{s}", positions=walks[s][i : i + window])
            while (msg := c.recv(0)) is not None:
                take(msg, time.time())
        behind = time.time() - (t0 + frames / fps)
        for s in range(n):
            c.close_stream(f"b{s}")
        deadline = time.time() + 60
        while len(closed) < n and time.time() < deadline:
            msg = c.recv(1.0)
            if msg is not None:
                take(msg, time.time())
        expected = int((frames - 1) / fps * 20) + 1
        intact = all(len(got[k]) and np.array_equal(np.concatenate([f.frame_index for f in got[k]]),
                                                    np.arange(expected)) for k in got)
        stats_ok = len(closed) == n
        # all-in: from the wall-clock send of a source frame to the play-out of the output frame that
        # answers it by a paced client (60 Hz jitter buffer), every frame of every stream
        mono_off = time.time() - time.monotonic()

        def all_in(delay_s: float | None, got=got, arrivals=arrivals, sends=sends, mono_off=mono_off,
                   waits: list[float] | None = None, extrapolate_s: float = 0.0,
                   jit: list[float] | None = None) -> list[float]:
            out = []
            for sid in got:
                shown: list[np.ndarray] = []
                play = played_at(arrivals[sid], delay_s=delay_s, extrapolate_s=extrapolate_s, shown=shown)
                if jit is not None:
                    jit.append(shown_jitter(shown))
                for (t_arr, f) in arrivals[sid]:
                    for fi, src in zip(f.frame_index, f.source_frame, strict=True):
                        if int(fi) in play and int(src) // window < len(sends[sid]):
                            out.append(play[int(fi)] + mono_off - sends[sid][int(src) // window])
                            if waits is not None:
                                waits.append(play[int(fi)] - t_arr)
            return out

        buffer_waits: list[float] = []  # per frame: from its message's arrival to its play-out
        jit_plain: list[float] = []
        allin = all_in(None, waits=buffer_waits, jit=jit_plain)
        if name == "ours":
            extra_allin = {d: all_in(d) for d in playout_delays}
            if mode == "stream":  # the same arrivals played by a client that predicts one frame period ahead
                # (its initial delay one frame period shorter: the same initial slack as the interpolating client's)
                jit_ex: list[float] = []
                period = 1.0 / PlayoutConfig().fps
                ex_allin = all_in(PlayoutConfig().delay_s - period, extrapolate_s=period, jit=jit_ex)
                extrapolated = (ex_allin, float(np.nanmean(jit_plain)), float(np.nanmean(jit_ex)))
        c.close()
        if w is not None:
            w.stop()
            w.join()
        res[name] = (np.percentile(lat, 50), np.percentile(lat, 99), intact and stats_ok, behind,
                     np.percentile(allin, 50) if allin else float("nan"),
                     np.percentile(allin, 99) if allin else float("nan"))
        if name == "ours":
            split = np.asarray(parts).reshape(-1, 4) * 1e3  # (messages, 4) ms
            parts_ms = {k: (float(np.percentile(split[:, i], 50)), float(np.percentile(split[:, i], 99)))
                        for i, k in enumerate(PARTS)} if len(split) else {}
            if buffer_waits:  # not part of the socket latency: what the paced client adds on top of it
                parts_ms["playout wait (per frame)"] = (float(np.percentile(buffer_waits, 50) * 1e3),
                                                        float(np.percentile(buffer_waits, 99) * 1e3))
    nan = float("nan")
    (o50, o99, ok, behind, a50, a99) = res["ours"]
    (n50, n99, nok, _, b50, b99) = res.get("naive", (nan, nan, None, nan, nan, nan))
    if mode == "chunk" and not ok:
        report.ok = False
    what = label or f"{mode} mode"
    if mode == "stream":
        what += f" (hop {hop}, lookahead {look}, windows of {window} source frames)"
    note = f"{n} streams x {secs:g} s at 30 fps; no drop/reorder: {ok} (naive {nok}); sender lag {behind:.2f} s"
    def ms(x: float) -> float | None:  # the naive column, if it ran
        return x * 1e3 if naive else None

    report.add(f"end-to-end latency p50, {what}", o50 * 1e3, ms(n50), "ms", note)
    report.add(f"end-to-end latency p99, {what}", o99 * 1e3, ms(n99), "ms", "")
    report.add(f"all-in latency p50 (source frame sent -> played by a 60 Hz paced client), {what}", a50 * 1e3,
               ms(b50), "ms", f"algorithmic part: {(hop + look) / 20 * 1000 if mode == 'stream' else 9800:.0f} ms")
    report.add(f"all-in latency p99, {what}", a99 * 1e3, ms(b99), "ms", "")
    for d, vals in extra_allin.items():
        if vals:
            report.add(f"all-in latency p50 / p99 with the paced client's initial delay {d * 1e3:g} ms, {what}",
                       float(np.percentile(vals, 50) * 1e3), None, "ms",
                       f"p99 {np.percentile(vals, 99) * 1e3:.0f} ms, from the same arrivals")
    ex = {}
    if extrapolated and extrapolated[0]:
        vals, j0, j1 = extrapolated
        e50, e99 = float(np.percentile(vals, 50) * 1e3), float(np.percentile(vals, 99) * 1e3)
        report.add(f"all-in latency p50 / p99 by a client predicting 50 ms past the newest frame, {what}", e50, None,
                   "ms", f"p99 {e99:.0f} ms, from the same arrivals; what it shows jitters {j1:.2f} mm/sample^2 "
                         f"(interpolating only: {j0:.2f})")
        ex = {"allin_extrapolating_ms": (e50, e99), "shown_jitter_mm": (j0, j1)}
    return {"socket_p50_ms": o50 * 1e3, "socket_p99_ms": o99 * 1e3, "allin_p50_ms": a50 * 1e3,
            "allin_p99_ms": a99 * 1e3, "intact": bool(ok), **ex,
            "allin_by_delay_ms": {d * 1e3: (float(np.percentile(v, 50) * 1e3), float(np.percentile(v, 99) * 1e3))
                                  for d, v in extra_allin.items() if v},
            "parts_ms": parts_ms}



def serve_live(st, report: BenchReport, cfg: BenchConfig) -> None:
    """The live row as deployed: ``morphostyle serve --threads 1`` in its own process (it does not share this
    process's interpreter lock with the clients), or with ``cfg.serve_workers`` > 1 a ``morphostyle broker`` in
    front of that many (one per core); ``cfg.streams`` streams at ``serve_hop`` / ``serve_lookahead``, one source
    frame a window; no naive column."""
    from morphostyle.runtime.cluster_bench import cluster, free_port, start_process, stop_processes

    weights = ["--weights", cfg.weights] if cfg.weights else []
    if cfg.serve_workers > 1:  # (the cluster's workers run on the CPU, one thread each)
        with cluster(cfg.serve_workers, untrained=False, serve_args=tuple(weights)) as cl:
            sockets(st, report, cfg, "stream", cfg.serve_hop, cfg.serve_lookahead,
                    f"live, a broker in front of {cfg.serve_workers} workers", window=1, naive=False,
                    endpoint=cl.broker["endpoint"])
        return
    device = ["--device", cfg.device] if cfg.device != "auto" else []
    proc, line = start_process(["serve", "--bind", f"tcp://127.0.0.1:{free_port()}", "--no-pub", "--threads", "1",
                                *weights, *device])
    try:
        sockets(st, report, cfg, "stream", cfg.serve_hop, cfg.serve_lookahead, "live, worker in its own process",
                window=1, naive=False, endpoint=line["endpoint"])
    finally:
        stop_processes([proc])


def rss_mib(pid: int | str = "self") -> float:
    """Resident memory of a process (``/proc/<pid>/status`` VmRSS), MiB; NaN where there is no /proc."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def run_soak(streams: int = 100, seconds: float = 120.0, warm_s: float = 20.0, clients: int = 10,
             window: int = 10, device: str = "cpu") -> dict:
    """A soak run: ``streams`` chunk-mode streams of a 20 fps walk at their native rate for ``seconds``,
    over ``clients`` connections to a worker in this process (its limits raised to hold them all). The
    report: frames sent and received, frames lost (expected but never received) and reordered (a frame
    index not one more than the last), errors by code, and this process's RSS (worker and clients) after
    ``warm_s``, at the end and every 10 s."""
    from morphostyle.protocol.client import Client
    from morphostyle.protocol.limits import Limits
    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.log import JsonLog
    from morphostyle.runtime.synth import synthetic_walk
    from morphostyle.runtime.worker import Worker

    st = _stylizer(device)
    per = -(-streams // clients)
    limits = Limits(max_open_streams=max(64, streams + 8), max_streams_per_client=max(16, per))  # + reserve_streams
    cfg = WorkerConfig(bind="tcp://127.0.0.1:0", pub=None, limits=limits, max_pending_windows=max(4096, 64 * streams))
    w = Worker(st, cfg, log=JsonLog(stream=None)).run_in_thread()
    fps = 20.0
    frames = int(seconds * fps)
    walk = synthetic_walk(frames + window, fps=fps)
    conns = [Client(w.endpoint, timeout=120, name=f"soak-{k}") for k in range(clients)]
    sids = [f"s{i}" for i in range(streams)]
    owner = {sid: conns[i % clients] for i, sid in enumerate(sids)}
    for sid in sids:
        owner[sid].open_stream(sid, fps=fps, style="proud", target="tall")
    last = {sid: -1 for sid in sids}
    got = dict.fromkeys(sids, 0)
    reordered = 0
    errors: dict[str, int] = {}
    closed: set[str] = set()

    def take(msg: m.Message) -> None:
        nonlocal reordered
        if isinstance(msg, m.Frames):
            for f in msg.frame_index:
                reordered += int(f) != last[msg.stream] + 1
                last[msg.stream] = max(last[msg.stream], int(f))
            got[msg.stream] += len(msg.frame_index)
        elif isinstance(msg, m.Error):
            errors[msg.code] = errors.get(msg.code, 0) + 1
        elif isinstance(msg, m.Closed):
            closed.add(msg.stream)

    def drain(timeout: float = 0.0) -> None:
        for c in conns:
            while (msg := c.recv(timeout)) is not None:
                take(msg)

    t0 = time.monotonic()
    rss_warm = None
    trace: list[float] = []  # RSS every 10 s
    sent = 0
    for i in range(0, frames, window):
        delay = t0 + (i + window) / fps - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for sid in sids:
            owner[sid].send_window(sid, positions=walk[i : i + window])
        sent += window
        drain()
        if rss_warm is None and time.monotonic() - t0 >= warm_s:
            rss_warm = rss_mib()
        if time.monotonic() - t0 >= 10.0 * (len(trace) + 1):
            trace.append(round(rss_mib(), 1))
    behind = time.monotonic() - (t0 + frames / fps)
    rss_end = rss_mib()
    for sid in sids:
        owner[sid].close_stream(sid)
    deadline = time.monotonic() + 120
    while len(closed) < streams and time.monotonic() < deadline:
        drain(0.05)
    wall = time.monotonic() - t0
    for c in conns:
        c.close()
    w.stop()
    w.join()
    lost = sum(max(sent - got[sid], 0) for sid in sids)
    return {"streams": streams, "clients": clients, "seconds": seconds, "frames_sent": sent * streams,
            "frames_received": sum(got.values()), "frames_lost": lost, "frames_reordered": reordered,
            "errors": errors, "closed": len(closed), "sender_lag_s": round(behind, 2), "wall_s": round(wall, 1),
            "rss_warm_mib": round(rss_warm if rss_warm is not None else rss_end, 1), "rss_end_mib": round(rss_end, 1),
            "rss_every_10s_mib": trace, "ok": lost == 0 and reordered == 0 and not errors and len(closed) == streams}


def run_bench(cfg: BenchConfig = BenchConfig()) -> BenchReport:
    st = _stylizer(cfg.device, cfg.weights)
    report = BenchReport()
    machine = f"{platform.machine()}, {threading.active_count()} threads, torch threads 1, device {st.device}"
    chunk_latency(st, report, 3 if cfg.quick else 20)
    capacity(st, report, cfg)
    live_window(st, report, cfg)
    if st.device.type == "cpu":
        precision(st, report, cfg)
    sockets(st, report, cfg, "chunk")
    sockets(st, report, cfg, "stream")
    sockets(st, report, cfg, "stream", cfg.live_hop, cfg.live_lookahead, "live")
    serve_live(st, report, cfg)
    tradeoff(st, report, cfg)
    vmc_pacing(st, report, cfg)
    report.rows.insert(0, {"what": "machine", "ours": machine, "naive": st.checkpoint_id, "ratio": None,
                           "unit": "", "note": ""})
    return report


SO_TIMESTAMP = getattr(__import__("socket"), "SO_TIMESTAMP", 29)  # Linux: kernel receive time of a datagram


def udp_receiver(times: list[float], stop: threading.Event):
    """A UDP socket on 127.0.0.1 and a thread appending each datagram's arrival time to ``times``: the
    kernel's receive timestamp (SO_TIMESTAMP) where the platform gives one, so that the receiving thread's
    own scheduling does not show as a gap; else the time it was read."""
    import socket
    import struct

    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    u.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    try:
        u.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMP, 1)
        kernel = True
    except OSError:  # pragma: no cover - other platforms
        kernel = False
    u.bind(("127.0.0.1", 0))
    u.settimeout(0.2)

    def run() -> None:
        while not stop.is_set():
            try:
                _, anc, _, _ = u.recvmsg(65536, socket.CMSG_SPACE(16))
            except TimeoutError:
                continue
            except OSError:
                return
            t = time.time()
            for level, kind, data in anc:
                if kernel and level == socket.SOL_SOCKET and kind == SO_TIMESTAMP and len(data) >= 16:
                    sec, usec = struct.unpack("qq", data[:16])
                    t = sec + usec * 1e-6
            times.append(t)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return u, th


def vmc_pacing(st, report: BenchReport, cfg: BenchConfig) -> None:
    """Two ``morphostyle vmc`` processes (paced at 60 Hz, and one bundle per frame) on the PUB socket of a
    worker in this process, one stream-mode stream at the performer's rate, and kernel-timestamped UDP
    receivers: the gaps between bundles each receiver saw."""
    import json

    from morphostyle.protocol.client import Client
    from morphostyle.runtime.cluster_bench import start_process
    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.log import JsonLog
    from morphostyle.runtime.synth import synthetic_walk
    from morphostyle.runtime.worker import Worker

    secs = 5.0 if cfg.quick else cfg.vmc_seconds
    hop, look = cfg.live_hop, cfg.live_lookahead
    walk = synthetic_walk(int(secs * 30), fps=30.0)
    w = Worker(st, WorkerConfig(bind="tcp://127.0.0.1:0", pub="tcp://127.0.0.1:0"),
               log=JsonLog(stream=None)).run_in_thread()
    rx: dict[int, list[float]] = {60: [], 0: []}
    stop = threading.Event()
    socks, threads, procs = [], [], {}
    stats: dict = {}
    try:
        for rate in (60, 0):
            u, th = udp_receiver(rx[rate], stop)
            socks.append(u)
            threads.append(th)
            procs[rate], _ = start_process(  # its first line: {"event": "bridging"}
                ["vmc", "--pub", w.pub_endpoint, "--stream", "vmc", "--osc", f"127.0.0.1:{u.getsockname()[1]}",
                 "--rate", str(rate), "--duration", str(secs + 12)])
        time.sleep(1.0)  # subscriptions reach the PUB socket
        with Client(w.endpoint, timeout=60) as c:
            c.open_stream("vmc", fps=30.0, mode="stream", hop=hop, lookahead=look)
            t0 = time.monotonic()
            for i in range(0, len(walk), 3):
                time.sleep(max(t0 + (i + 3) / 30.0 - time.monotonic(), 0.0))
                c.send_window("vmc", positions=walk[i : i + 3])
            c.close_stream("vmc")
            list(c.frames("vmc"))
        for rate, proc in procs.items():
            out, _ = proc.communicate(timeout=secs + 60)
            last = out.strip().splitlines()[-1] if out.strip() else "{}"
            if rate == 60:
                stats = json.loads(last).get("playout", {}).get("vmc", {})
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
        stop.set()
        for t in threads:
            t.join(1)
        for u in socks:
            u.close()
        w.stop()
        w.join()

    def gaps(times: list[float]) -> np.ndarray:
        return np.diff(np.asarray(times)) * 1000 if len(times) > 1 else np.array([np.nan])  # (n - 1,) ms

    ours, naive = gaps(rx[60]), gaps(rx[0])
    note = (f"{secs:g} s stream mode hop {hop} lookahead {look}, bridges as processes, kernel receive times; "
            f"paced 60 Hz: {len(rx[60])} bundles, "
            f"buffer delay median {stats.get('delay_s', float('nan')) * 1000:.0f} ms (largest "
            f"{stats.get('delay_max_s', float('nan')) * 1000:.0f} ms), {stats.get('underruns', 0)} samples found it "
            f"dry; naive: one per frame, {len(rx[0])} bundles")
    report.add("VMC: largest gap between bundles", float(ours.max()), float(naive.max()), "ms", note)
    report.add("VMC: 99th-percentile gap between bundles", float(np.percentile(ours, 99)),
               float(np.percentile(naive, 99)), "ms", "")
