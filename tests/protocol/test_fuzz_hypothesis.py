"""Structure-aware fuzzing: messages built field by field from the wire specs (``protocol/fields.py``), so
that most are valid and the rest break one rule at a time, not random bytes.

* the codec: a message that builds encodes, decodes and equals itself (``messages.same``), unless it
  names a protocol version this peer does not speak (refused with ``bad_version``); one that does not
  build is refused with a typed ``ProtocolError``;
* a real worker (in a thread, real loopback sockets): sequences of such client messages on fresh
  connections are each answered without an ``internal`` error, and a healthy stream opened after them gets
  every frame in order.

Hypothesis is derandomized with bounded examples (the whole file runs in well under 30 s).
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np
import pytest
import zmq
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import decode, encode
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.fields import Array, Bool, Float, Int, LimitsSpec, Map, Opt, Seq, Spec, Str, Struct, specs_of
from morphostyle.protocol.limits import DEFAULT_LIMITS, LIMIT_CEILINGS
from morphostyle.protocol.version import PROTOCOL_VERSION

SETTINGS = settings(derandomize=True, deadline=None, max_examples=80, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                           HealthCheck.data_too_large])
CLIENT = sorted((t, m.MESSAGE_TYPES[t]) for t in m.CLIENT_TYPES)
COUNTS: Counter[str] = Counter()
TRIES = 8  # drafts of one struct before giving up


def mostly(valid: st.SearchStrategy, edge: st.SearchStrategy) -> st.SearchStrategy:
    """``valid`` nine times in ten, else ``edge`` (a value at or past a bound)."""

    @st.composite
    def pick(draw):
        return draw(edge if draw(st.integers(0, 9)) == 0 else valid)

    return pick()


def value_of(spec: Spec, dims: dict[str, int], depth: int = 0) -> st.SearchStrategy:
    """A strategy for a Python-side value of ``spec``: mostly valid, sometimes at or past its bounds."""
    if isinstance(spec, Opt):
        inner = value_of(spec.inner, dims, depth)

        @st.composite
        def opt(draw):
            return None if draw(st.booleans()) else draw(inner)

        return opt()
    if isinstance(spec, Str):
        if spec.kind == "enum":
            return mostly(st.sampled_from(spec.ordered), st.sampled_from(["", "nope"]))
        if spec.kind == "id":
            return mostly(st.from_regex(r"\A[A-Za-z0-9_.:\-]{1,12}\Z"), st.sampled_from(["", "a b", "x" * 70]))
        if spec.kind == "version":
            return mostly(st.just(PROTOCOL_VERSION), st.sampled_from(["1.0", "1.9", "2.0", "one"]))
        if spec.kind == "text":
            return mostly(st.sampled_from(["a tall heavy man", "a proud walk", "walks"]),
                          st.sampled_from(["", "x\x01"]) | st.text(max_size=30))
        return mostly(st.text(st.characters(min_codepoint=32, max_codepoint=126), min_size=1, max_size=16),
                      st.text(max_size=16))
    if isinstance(spec, Int):
        lo, hi = max(spec.lo, -(2**63)), min(spec.hi, 2**63 - 1)
        return mostly(st.integers(lo, min(hi, lo + 1000)), st.sampled_from([lo, hi, lo - 1, hi + 1]))
    if isinstance(spec, Float):
        lo, hi = spec.lo, spec.hi
        return mostly(st.floats(lo, hi, exclude_min=spec.lo_open, allow_nan=False),
                      st.sampled_from([lo, hi, float("nan"), float("inf"), hi * 2 + 1]))
    if isinstance(spec, Bool):
        return st.booleans()
    if isinstance(spec, Seq):
        return st.lists(value_of(spec.item, dims, depth + 1), max_size=3)
    if isinstance(spec, Map):
        return st.dictionaries(value_of(spec.key, dims, depth + 1), value_of(spec.value, dims, depth + 1),
                               max_size=min(spec.max_n, 3))
    if isinstance(spec, Array):
        return array_of(spec, dims)
    if isinstance(spec, Struct):
        return st.none() if depth > 3 else struct_of(spec.cls, dims, depth + 1)
    if isinstance(spec, LimitsSpec):
        return st.just(DEFAULT_LIMITS)
    raise AssertionError(f"no strategy for {type(spec).__name__}")


def array_of(spec: Array, dims: dict[str, int]) -> st.SearchStrategy:
    shape = tuple(d if isinstance(d, int) else dims.setdefault(d, 4) for d in spec.shape)

    @st.composite
    def make(draw):
        wrong = draw(st.integers(0, 19)) == 0  # one in twenty: a wrong size on one axis, huge values
        s = list(shape)
        if wrong:
            s[draw(st.integers(0, len(s) - 1))] += 1
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        if spec.is_float:
            a = rng.normal(scale=1e6 if wrong else 0.5, size=s).astype(spec.dtype)
            if spec.unit_quat:
                a /= np.linalg.norm(a, axis=-1, keepdims=True)
            if draw(st.integers(0, 39)) == 0:
                a.flat[0] = np.nan
        else:
            a = rng.integers(spec.lo, spec.lo + 100, size=s).astype(spec.dtype)
        return a

    return make()


def struct_of(cls: type, dims: dict[str, int], depth: int = 0) -> st.SearchStrategy:
    head, body = specs_of(cls)

    @st.composite
    def make(draw):
        for _ in range(TRIES):  # cross-field rules (a kind and its fields) refuse many drafts: draw again
            kw = {}
            for name, spec, required, _ in head + body:
                if not required and draw(st.booleans()):
                    continue  # its default
                kw[name] = draw(value_of(spec, dims, depth))
            try:
                return cls(**kw)
            except ProtocolError as exc:
                assert isinstance(exc.code, ErrorCode)  # the spec refused it, with a typed error
                COUNTS["refused"] += 1
        return None

    return make()


@st.composite
def client_message(draw):
    _, cls = draw(st.sampled_from(CLIENT))
    dims = {"F": draw(st.integers(1, 6)), "N": draw(st.integers(1, 6)), "R": draw(st.integers(9, 24)),
            "J": draw(st.sampled_from([22, 5]))}
    return draw(struct_of(cls, dims))


@settings(SETTINGS, max_examples=300)  # enough built messages to cover every client type
@given(client_message())
def test_built_messages_round_trip_through_the_codec(msg):
    COUNTS["built" if msg is not None else "gave_up"] += 1
    assume(msg is not None)
    frames = [bytes(f) for f in encode(msg)]
    try:
        back = decode(frames, LIMIT_CEILINGS)
    except ProtocolError as exc:  # a version this peer does not speak builds, and is refused on arrival
        assert exc.code == ErrorCode.BAD_VERSION and msg.version != PROTOCOL_VERSION, exc
        return
    assert m.same(back, msg), (msg.TYPE, back)
    COUNTS[msg.TYPE] += 1


def test_the_strategy_builds_most_message_types():
    if not COUNTS:
        pytest.skip("runs after the round-trip property")
    assert COUNTS["built"] > 50, COUNTS
    assert sum(1 for t, _ in CLIENT if COUNTS[t] > 0) >= len(CLIENT) - 1, COUNTS


@pytest.fixture(scope="module")
def worker():
    import torch

    from morphostyle.model.infer.stylizer import Stylizer
    from morphostyle.runtime.config import WorkerConfig
    from morphostyle.runtime.log import JsonLog
    from morphostyle.runtime.worker import Worker

    torch.set_num_threads(1)
    w = Worker(Stylizer.untrained(seed=0), WorkerConfig(bind="tcp://127.0.0.1:0", pub=None),
               log=JsonLog.null()).run_in_thread()
    w.offload.processes = False  # captions and text bodies in the offload thread: no process start-up here
    yield w
    w.stop()
    w.join()


def answers(sock: zmq.Socket, msgs: list[m.Message], timeout: float = 20.0) -> list[m.Message]:
    """Send hello, ``msgs`` and a stats probe on ``sock``; every reply until the probe's."""
    sock.send_multipart(encode(m.Hello(client="hypothesis 1.0", seq=0)))
    for i, msg in enumerate(msgs, 1):
        sock.send_multipart(encode(msg.replace(seq=i) if msg.seq is not None else msg))
    sock.send_multipart(encode(m.StatsRequest(seq=len(msgs) + 1, msg_id="probe")))
    out: list[m.Message] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not sock.poll(100):
            continue
        reply = decode(sock.recv_multipart(), LIMIT_CEILINGS)
        out.append(reply)
        if isinstance(reply, m.StatsReply) and reply.reply_to == "probe":
            return out
    raise AssertionError(f"no answer to the probe within {timeout} s; got {[r.TYPE for r in out]}")


@settings(SETTINGS, max_examples=15)
@given(st.lists(client_message(), min_size=1, max_size=6))
def test_worker_answers_structured_message_sequences(worker, msgs):
    msgs = [x for x in msgs if x is not None and not isinstance(x, m.Hello)]
    assume(msgs)
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(worker.endpoint)
    try:
        replies = answers(sock, msgs)
    finally:
        sock.close(0)
    internal = [r for r in replies if isinstance(r, m.Error) and r.code == ErrorCode.INTERNAL.value]
    assert not internal, internal


def test_a_healthy_stream_after_the_campaign(worker):
    from tests_helpers import synthetic_walk

    from morphostyle.protocol.client import Client

    walk = synthetic_walk(300, fps=20.0).astype(np.float32)
    with Client(worker.endpoint) as c:
        c.open_stream("after", fps=20.0, mode="stream", hop=10, lookahead=0)
        for i in range(0, len(walk), 10):
            c.send_window("after", positions=walk[i : i + 10])
        c.close_stream("after")
        idx = np.concatenate([f.frame_index for f in c.frames("after", timeout=60)])
    assert np.array_equal(idx, np.arange(len(idx))) and len(idx) >= 290
