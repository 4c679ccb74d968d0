"""Fuzzing the codec: whatever bytes arrive, ``decode`` returns a valid message or raises ``ProtocolError``.

Hypothesis property tests (derandomized) over random frames, byte-mutated valid messages and
structurally mutated ones (a field replaced by any msgpack value), plus a bounded deterministic loop
of at least 100,000 malformed messages (seeded ``random.Random``; ``MORPHOSTYLE_FUZZ_N`` changes the
count) that also checks that nothing slower than the codec's own checks is reached. A separate test
measures with ``tracemalloc`` that refused messages never allocate more than a small multiple of their
msgpack frames, whatever shapes they declare.
"""

from __future__ import annotations

import math
import os
import random
import time
import tracemalloc
from collections import Counter

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import decode, encode
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.examples import example_messages
from morphostyle.protocol.limits import DEFAULT_LIMITS

EXAMPLES = example_messages(seed=1, frames=6)
CORPUS = [[bytes(f) for f in encode(x)] for x in EXAMPLES]
FUZZ_N = int(os.environ.get("MORPHOSTYLE_FUZZ_N", "100000"))
SETTINGS = settings(derandomize=True, deadline=None, max_examples=300,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _decode_or_protocol_error(frames) -> ProtocolError | m.Message:
    try:
        return decode(frames, DEFAULT_LIMITS)
    except ProtocolError as exc:
        assert isinstance(exc.code, ErrorCode)
        assert exc.seq is None or (type(exc.seq) is int and exc.seq >= 0)
        return exc


# ---------------------------------------------------------------------------------------------
# hypothesis
# ---------------------------------------------------------------------------------------------

msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=80) | st.binary(max_size=16),
    lambda children: st.lists(children, max_size=6) | st.dictionaries(st.text(max_size=12), children, max_size=6),
    max_leaves=20,
)


@SETTINGS
@given(st.lists(st.binary(max_size=300), max_size=12))
def test_random_frames(frames):
    _decode_or_protocol_error(frames)


@SETTINGS
@given(st.sampled_from(range(len(CORPUS))), st.data())
def test_byte_mutations_of_valid_messages(index, data):
    frames = [bytearray(f) for f in CORPUS[index]]
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(frames) - 1))
        op = data.draw(st.sampled_from(["flip", "cut", "grow", "drop", "dup"]))
        f = frames[i]
        if op == "flip" and f:
            pos = data.draw(st.integers(0, len(f) - 1))
            f[pos] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del f[data.draw(st.integers(0, len(f))):]
        elif op == "grow":
            f.extend(data.draw(st.binary(min_size=1, max_size=16)))
        elif op == "drop" and len(frames) > 1:
            frames.pop(i)
        elif op == "dup":
            frames.insert(i, bytearray(f))
    result = _decode_or_protocol_error([bytes(f) for f in frames])
    if isinstance(result, m.Message):  # survived: it must be a valid message that re-encodes
        assert m.same(decode(encode(result)), result)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:8]):
            yield from _paths(v, (*prefix, i))


def _set(obj, path, value):
    for key in path[:-1]:
        obj = obj[key]
    obj[path[-1]] = value


@settings(SETTINGS, max_examples=200)
@given(st.sampled_from(range(len(CORPUS))), st.booleans(), st.data(), msgpack_values)
def test_structured_mutations(index, in_header, data, value):
    frames = list(CORPUS[index])
    which = 0 if in_header else 1
    tree = msgpack.unpackb(frames[which])
    paths = [p for p in _paths(tree) if p]
    if not paths:
        return
    path = data.draw(st.sampled_from(paths))
    _set(tree, path, value)
    frames[which] = msgpack.packb(tree, use_bin_type=True)
    result = _decode_or_protocol_error(frames)
    if isinstance(result, m.Message):
        assert m.same(decode(encode(result)), result)


# ---------------------------------------------------------------------------------------------
# the bounded deterministic loop
# ---------------------------------------------------------------------------------------------

NASTY = [None, True, False, -1, 0, 2**31, 2**63, 2**64 - 1, -(2**63), 1e308, -0.0, math.nan, math.inf, "",
         "x" * 2000, "\x00", "é", "<f8", ">f4", [], {}, [1] * 300, {"a": 1}, b"\x00\x01",
         {"buffer": 0, "dtype": "<f4", "shape": [2**40, 22, 3]}, {"buffer": 9, "dtype": "<f4", "shape": [1]},
         [2**40, 22, 3], [0], [-1, 3], [1.5], "2.0", "1.9", "window", "hello", "frames", "s1"]


class Mutator:
    """Seeded malformed-message generator over the valid corpus."""

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.trees = [(msgpack.unpackb(c[0]), msgpack.unpackb(c[1])) for c in CORPUS]
        self.paths = [([p for p in _paths(h) if p], [p for p in _paths(b) if p]) for h, b in self.trees]

    def __call__(self) -> list[bytes]:
        rng = self.rng
        k = rng.randrange(len(CORPUS))
        frames = list(CORPUS[k])
        op = rng.randrange(9)
        if op == 0:  # random bytes
            return [rng.randbytes(rng.randrange(0, 48)) for _ in range(rng.randrange(0, 5))]
        if op == 1:  # flip bytes of the header or the content
            i = rng.randrange(2)
            f = bytearray(frames[i])
            for _ in range(rng.randrange(1, 4)):
                f[rng.randrange(len(f))] = rng.randrange(256)
            frames[i] = bytes(f)
        elif op == 2:  # truncate or extend the header or the content
            i = rng.randrange(2)
            cut = rng.randrange(len(frames[i]))
            frames[i] = frames[i][:cut] if rng.random() < 0.7 else frames[i] + rng.randbytes(rng.randrange(1, 9))
        elif op == 3:  # buffers: drop, add, resize
            choice = rng.randrange(3)
            if choice == 0 and len(frames) > 2:
                frames.pop(rng.randrange(2, len(frames)))
            elif choice == 1:
                frames.append(rng.randbytes(rng.randrange(0, 64)))
            elif len(frames) > 2:
                j = rng.randrange(2, len(frames))
                frames[j] = frames[j][: rng.randrange(len(frames[j]))]
            else:
                frames.extend([b""] * rng.randrange(7, 12))
        elif op in (4, 5, 6):  # replace, delete or add a header or content field (structure kept)
            i = 0 if op == 4 else 1
            head, body = self.trees[k]
            tree = msgpack.unpackb(frames[i])
            paths = self.paths[k][i]
            if not paths:
                tree = rng.choice(NASTY)
            else:
                path = rng.choice(paths)
                action = rng.randrange(3)
                if action == 0:
                    _set(tree, path, rng.choice(NASTY))
                elif action == 1:
                    parent = tree
                    for key in path[:-1]:
                        parent = parent[key]
                    if isinstance(parent, dict):
                        del parent[path[-1]]
                    else:
                        parent.append(rng.choice(NASTY))
                else:
                    parent = tree
                    for key in path[:-1]:
                        parent = parent[key]
                    if isinstance(parent, dict):
                        parent[rng.choice(["extra", "speed", "kind", "buffer", "x" * 70])] = rng.choice(NASTY)
                    else:
                        parent.insert(0, rng.choice(NASTY))
            frames[i] = msgpack.packb(tree, use_bin_type=True)
        elif op == 7:  # non-finite or huge floats into an array buffer
            if len(frames) > 2:
                j = rng.randrange(2, len(frames))
                buf = bytearray(frames[j])
                if len(buf) >= 4:
                    pos = rng.randrange(len(buf) // 4) * 4
                    buf[pos:pos + 4] = np.float32(rng.choice([np.nan, np.inf, -np.inf, 1e30])).tobytes()
                frames[j] = bytes(buf)
            else:
                frames.insert(2, b"\x00" * rng.randrange(1, 16))
        else:  # whole frames swapped or repeated
            if rng.random() < 0.5:
                frames[0], frames[1] = frames[1], frames[0]
            else:
                frames = frames[:1] + frames
        return frames


def test_bounded_fuzz_loop_of_100k_malformed_messages():
    mutate = Mutator(seed=20240601)
    codes: Counter[str] = Counter()
    survived = 0
    t0 = time.perf_counter()
    tries = 0
    while sum(codes.values()) < FUZZ_N:
        frames = mutate()
        tries += 1
        try:
            msg = decode(frames, DEFAULT_LIMITS)
        except ProtocolError as exc:
            codes[exc.code.value] += 1
            continue
        except Exception as exc:  # pragma: no cover - the failure this test exists to find
            raise AssertionError(f"decode raised {type(exc).__name__}: {exc} for {frames!r}") from exc
        survived += 1  # a mutation that left a valid message (e.g. a float changed inside a buffer)
        assert isinstance(msg, m.Message)
    elapsed = time.perf_counter() - t0
    print(f"\nfuzz: {sum(codes.values())} malformed messages refused, {survived} mutations still valid, "
          f"{tries} tries in {elapsed:.2f} s ({tries / elapsed:,.0f}/s); codes: {dict(codes.most_common())}")
    assert sum(codes.values()) >= FUZZ_N
    # the loop reaches deep checks, not only the msgpack layer
    for code in ("malformed", "bad_version", "unknown_type", "missing_field", "unknown_field", "bad_field",
                 "bad_array", "non_finite", "too_large", "too_many_buffers"):
        assert codes[code] > 0, f"the fuzz loop never produced {code}"


def test_refused_messages_never_allocate_past_their_frames():
    mutate = Mutator(seed=7)
    tracemalloc.start()
    try:
        worst = 0.0
        for _ in range(3000):
            frames = mutate()
            msgpack_bytes = sum(len(f) for f in frames[:2])
            tracemalloc.reset_peak()
            before = tracemalloc.get_traced_memory()[0]
            try:
                decode(frames, DEFAULT_LIMITS)
            except ProtocolError:
                pass
            peak = tracemalloc.get_traced_memory()[1] - before
            bound = 16 * msgpack_bytes + 64 * 1024
            assert peak <= bound, f"decode allocated {peak} bytes for {msgpack_bytes} bytes of msgpack"
            worst = max(worst, peak / bound)
    finally:
        tracemalloc.stop()
    print(f"\nworst allocation / bound = {worst:.3f}")
