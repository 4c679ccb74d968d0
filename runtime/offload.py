"""Slow requests off the event loop: text encoding, reference styles and body fitting in a process pool.

Encoding a caption or a body text (the first one loads a text model), encoding a long reference
motion or fitting a body can take seconds; done in the event loop it would stall the frames of
every other stream, and done in a thread it still would (the thread shares the worker's GIL). ``Offload``
runs that work (``slow`` says which messages need it) in a separate process: a
``concurrent.futures.ProcessPoolExecutor`` with a spawn context, started on the first slow request
and initialised once with a copy of the worker's Stylizer (its text and shape models loaded and warmed
there, at a lower CPU priority). A small thread pool in the worker only waits for the process's answer.
The answer (a style code with its reference features, a body) comes back to that thread, which
seeds the Stylizer's style cache with it (``adopt``), and then to the event loop, which serves the message
as usual, using the precomputed result (``take``). Until then the later messages of the same connection
and stream are held, in order (``hold``), so that what a stream computes still depends only on the order
of its messages; other streams and connections go on meanwhile. The backlog of one stream is bounded
(``max_held``; more: ``overloaded``). Without a Stylizer that can be copied to a process (or with
``processes=False``) the work runs in the threads, as ``submit``'s ``work``.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
import threading
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from typing import Any

import numpy as np

from morphostyle.protocol import messages as m
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.runtime.fairness import Overloaded

SWITCH_INTERVAL_S = 0.0005  # GIL switch interval while slow work runs beside the event loop
CHILD_NICE = 19  # the offload process runs at this lower CPU priority than the worker's streams
CHILD_STYLE_IDS = 4  # references the offload process keeps (its own StyleBank; the worker's keeps the ids)
PROCESS_FRAMES = 512  # references this long (rows) or longer are encoded in the process; shorter ones in a thread
WARM_TEXTS = ("a tall heavy man", "a proud walk")  # encoded once when the offload process starts

_CHILD: dict[str, Any] = {}  # in the offload process: its StyleBank and BodyBank


def slow(msg: m.Message) -> bool:
    """Whether serving ``msg`` may take long: a caption, a reference style, a body that is not a preset."""
    if isinstance(msg, (m.OpenStream, m.SetStyle)):
        if msg.caption is not None or msg.style.kind == "reference":
            return True
    if isinstance(msg, (m.OpenStream, m.SetBody)):
        return msg.target.kind != "preset"
    return False


def child_init(blob: bytes, max_frames: int, nice: int = CHILD_NICE) -> None:
    """Start of the offload process: lower its priority, load the Stylizer copy, warm the text models."""
    try:
        os.nice(nice)
    except OSError:  # pragma: no cover - some platforms refuse
        pass
    from morphostyle.runtime.native import bound_native_caches

    bound_native_caches()
    import torch

    torch.set_num_threads(1)
    from morphostyle.model.nets.text_encoder import encode_texts
    from morphostyle.model.text2shape import text_to_shape
    from morphostyle.runtime.banks import BodyBank, StyleBank

    stylizer = pickle.loads(blob)
    _CHILD["styles"] = StyleBank(stylizer, CHILD_STYLE_IDS, cache=True, max_frames=max_frames)
    _CHILD["bodies"] = BodyBank(stylizer, stylizer.bodies.size)
    encode_texts(list(WARM_TEXTS))
    text_to_shape(WARM_TEXTS[0])


def child_resolve(style: m.Style | None, caption: str | None, target: m.Target | None) -> dict[str, Any]:
    """In the offload process: {"style": (features (R, 263), caption, code (S,)), "body": (id, Body)} of
    what was asked, or {"error": (code, text)} of a ``ProtocolError`` (which does not pickle)."""
    out: dict[str, Any] = {}
    try:
        if style is not None:
            ref = _CHILD["styles"].resolve(style, caption)
            code = ref.code().detach().cpu().numpy().astype(np.float32)  # (S,)
            out["style"] = (ref.features, ref.caption, code)
        if target is not None:
            out["body"] = _CHILD["bodies"].resolve(target)
    except ProtocolError as exc:
        return {"error": (exc.code.value, exc.detail)}
    return out


class Offload:
    """The pools, the work in flight by (connection, stream) key, and the messages held behind it.

    ``styles`` / ``bodies`` (the worker's ``StyleBank`` / ``BodyBank``) enable the process pool: their
    Stylizer is copied to it once, when the first slow request comes.
    """

    def __init__(self, threads: int = 1, max_held: int = 4096, *, styles: Any = None, bodies: Any = None,
                 processes: bool = True) -> None:
        self.pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="morphostyle-offload")
        self.threads = threads
        self.max_held = max_held
        self.styles = styles
        self.bodies = bodies
        self.processes = processes and styles is not None and bodies is not None
        self.procs: ProcessPoolExecutor | None = None
        self.lock = threading.Lock()
        self.inflight: dict[Any, tuple[Future, Any]] = {}
        self.held: dict[Any, deque[Any]] = {}
        self.results: dict[int, dict[str, Any]] = {}  # id(message) -> {"style": ..., "body": ...}
        self.saved_interval = sys.getswitchinterval()

    def busy(self, key: Any) -> bool:
        return key in self.inflight

    def hold(self, key: Any, item: Any) -> None:
        """Keep ``item`` until the work of ``key`` is done (raises ``Overloaded`` past ``max_held``)."""
        q = self.held.setdefault(key, deque())
        if len(q) >= self.max_held:
            raise Overloaded(f"{len(q)} messages of this stream wait behind a slow request; retry later", 500)
        q.append(item)

    def submit(self, key: Any, msg: m.Message, item: Any, work: Callable[[], dict[str, Any]]) -> None:
        """Start the slow part of ``msg`` (in the process pool, else ``work`` in a thread); ``item`` is
        served once it is done."""
        if not self.inflight:  # the event loop takes the GIL back within 0.5 ms while work runs
            self.saved_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self.saved_interval, SWITCH_INTERVAL_S))
        style, caption, target = self.request(msg) if self.processes else (None, None, None)
        if style is not None or target is not None:
            future = self.pool.submit(self.in_process, style, caption, target)
        else:
            future = self.pool.submit(work)
        self.inflight[key] = (future, item)
        self.results.pop(id(msg), None)

    def request(self, msg: m.Message) -> tuple[m.Style | None, str | None, m.Target | None]:
        """What the process computes for ``msg``: a reference style that has a caption or ``PROCESS_FRAMES``
        rows (a cached one's features when a new caption is asked) and its caption, a text body; (None, None,
        None) when all of it is cheap enough for a thread (short references, beta and skeleton bodies)."""
        style = target = caption = None
        if isinstance(msg, (m.OpenStream, m.SetStyle)):
            caption = msg.caption
            if msg.style.kind == "reference":
                rows = len(msg.style.features if msg.style.features is not None else msg.style.positions)
                if caption is not None or rows >= PROCESS_FRAMES:
                    style = msg.style
            elif msg.style.kind == "cached" and caption is not None:
                ref = self.styles.ids.get(msg.style.style_id)
                if ref is not None and ref.features is not None and caption != ref.caption:
                    style = m.Style(kind="reference", features=ref.features)
        if isinstance(msg, (m.OpenStream, m.SetBody)) and msg.target.kind == "text":
            target = msg.target
        if style is None and target is None:
            return None, None, None
        if isinstance(msg, (m.OpenStream, m.SetBody)) and msg.target.kind != "preset":
            target = msg.target  # with the rest: one precomputed result per message
        if style is None and isinstance(msg, (m.OpenStream, m.SetStyle)) and msg.style.kind == "reference":
            style = msg.style
        return style, caption, target

    def in_process(self, style: m.Style | None, caption: str | None, target: m.Target | None) -> dict[str, Any]:
        """In an offload thread: ask the process (started on first use) and wait for its answer."""
        if style is None and target is None:
            return {}
        out = self.start().submit(child_resolve, style, caption, target).result()
        if "error" in out:
            code, text = out["error"]
            raise ProtocolError(ErrorCode(code), text)
        if "style" in out:  # hashing the reference (milliseconds; hashlib lets the event loop run meanwhile)
            out["style"] = self.adopt(out["style"])
        return out

    def start(self) -> ProcessPoolExecutor:
        """The process pool, started (the Stylizer copied, the text models loaded there) on the first call;
        call it from a thread, not the event loop: the first call waits until the process has read the copy."""
        with self.lock:
            if self.procs is None:
                import multiprocessing

                blob = pickle.dumps(self.styles.stylizer)
                self.procs = ProcessPoolExecutor(
                    max_workers=self.threads, mp_context=multiprocessing.get_context("spawn"),
                    initializer=child_init, initargs=(blob, self.styles.max_frames))
                self.procs.submit(int).result()  # the process is up and initialised
            return self.procs

    def warm(self) -> Future:
        """Start the process pool now, in an offload thread (returns at once): a worker that expects slow
        requests saves their first one the start-up (a copy of the Stylizer and a Python process)."""
        return self.pool.submit(self.start)

    def adopt(self, value: tuple[np.ndarray, str | None, np.ndarray]) -> Any:
        """A style computed in the process -> the worker's ``StyleRef`` (same id and code as computed here),
        its code put in the Stylizer's style cache first."""
        import torch

        feats, caption, code = value
        st = self.styles.stylizer
        feats = np.asarray(feats, np.float32)  # (R, 263)
        key = (hashlib.sha256(feats.tobytes() + str(feats.shape).encode()).hexdigest(), caption, st.checkpoint_id)
        st.styles.put(key, torch.as_tensor(code, device=st.device))  # Stylizer.style_code's key
        return self.styles.resolve(m.Style(kind="reference", features=feats), caption)

    def done(self) -> list[tuple[Any, list[Any]]]:
        """(item, the items held behind it) of every finished work, its result kept for ``take``."""
        out = []
        for key, (future, item) in list(self.inflight.items()):
            if not future.done():
                continue
            del self.inflight[key]
            msg = item[1]
            exc = future.exception()
            self.results[id(msg)] = {"error": exc} if exc is not None else future.result()
            out.append((item, list(self.held.pop(key, ()))))
        if out and not self.inflight:
            sys.setswitchinterval(self.saved_interval)
        return out

    def take(self, msg: m.Message, what: str) -> Any:
        """The precomputed ``what`` ("style" or "body") of ``msg``, or None; an error of the work is raised."""
        res = self.results.get(id(msg))
        if res is None:
            return None
        if "error" in res:
            self.results.pop(id(msg), None)
            raise res["error"]
        value = res.pop(what, None)
        if not res:
            self.results.pop(id(msg), None)
        return value

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
        if self.procs is not None:
            self.procs.shutdown(wait=False, cancel_futures=True)
