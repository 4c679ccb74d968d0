"""Codec tests: round trip of every message type, zero copy, and every error class of SPEC.md section 8.

Raw frames are built by hand with msgpack where the codec itself would refuse to produce them, so
each test shows one specific defect being answered with its own error code (and with the offending
sequence number where the header could be read).
"""

from __future__ import annotations

import tracemalloc

import msgpack
import numpy as np
import pytest

from morphostyle.protocol import constants as C
from morphostyle.protocol import messages as m
from morphostyle.protocol.codec import (
    Sequencer,
    decode,
    decode_pub,
    encode,
    encode_pub,
    error_from,
    error_reply,
    pub_topic,
)
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.examples import declared_skeleton, example_messages
from morphostyle.protocol.limits import DEFAULT_LIMITS, Limits
from morphostyle.protocol.version import PROTOCOL_VERSION

EXAMPLES = example_messages()
E = ErrorCode


def _pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _head(mtype: str = "window", **kw) -> dict:
    head = {"version": "1.0", "type": mtype, "seq": 7, "ts": 1.7e9, "stream": "s1"}
    head.update(kw)
    return {k: v for k, v in head.items() if v is not _DROP}


_DROP = object()


def _window_frames(arr: np.ndarray | None = None, *, head: dict | None = None, desc: dict | None = None,
                   content: dict | None = None, extra_buffers: tuple[bytes, ...] = ()) -> list[bytes]:
    arr = np.zeros((4, 22, 3), np.float32) if arr is None else arr
    d = {"buffer": 0, "dtype": arr.dtype.str, "shape": list(arr.shape)}
    if desc:
        d.update(desc)
    body = {"first_frame": 0, "positions": d} if content is None else content
    return [_pack(head or _head()), _pack(body), arr.tobytes(), *extra_buffers]


def _code(frames, limits: Limits = DEFAULT_LIMITS, **kw) -> ProtocolError:
    with pytest.raises(ProtocolError) as info:
        decode(frames, limits, **kw)
    return info.value


# ---------------------------------------------------------------------------------------------
# round trip and zero copy
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("msg", EXAMPLES, ids=[f"{i}-{x.TYPE}" for i, x in enumerate(EXAMPLES)])
def test_round_trip_every_example(msg):
    frames = encode(msg)
    back = decode([bytes(f) for f in frames])
    assert type(back) is type(msg)
    assert m.same(back, msg)
    # and the re-encoding is byte-identical (replay --verify compares bytes)
    assert [bytes(f) for f in encode(back)] == [bytes(f) for f in frames]


def test_examples_cover_every_message_type():
    assert {x.TYPE for x in EXAMPLES} == set(m.MESSAGE_TYPES)


def test_same_detects_differences():
    a = EXAMPLES[8]
    b = a.replace(positions=a.positions + np.float32(1e-3))
    assert not m.same(a, b)
    assert not m.same(a, a.replace(seq=a.seq + 1))
    assert m.same(a, a.replace())


def test_encode_passes_array_memory_without_copy():
    msg = next(x for x in EXAMPLES if x.TYPE == "frames")
    frames = encode(msg)
    assert len(frames) == 2 + 6
    bufs = frames[2:]
    for arr in (msg.frame_index, msg.source_frame, msg.positions, msg.rotations, msg.root, msg.heading):
        assert any(isinstance(b, memoryview) and np.shares_memory(np.frombuffer(b, np.uint8), arr) for b in bufs)


def test_decoded_arrays_are_read_only_views_on_the_received_buffers():
    msg = next(x for x in EXAMPLES if x.TYPE == "frames")
    received = [bytes(f) for f in encode(msg)]
    back = decode(received)
    for arr in (back.frame_index, back.positions, back.rotations, back.root, back.heading):
        assert not arr.flags.writeable
        assert any(np.shares_memory(arr, np.frombuffer(b, np.uint8)) for b in received[2:])
    # memoryviews of a writable bytearray are wrapped read-only too
    ba = [bytearray(f) for f in received]
    back2 = decode([memoryview(b) for b in ba])
    assert not back2.positions.flags.writeable
    assert np.shares_memory(back2.positions, np.frombuffer(ba[4], np.uint8))


def test_python_side_construction_normalizes_and_validates():
    w = m.Window(stream="s1", first_frame=np.int64(3), positions=np.zeros((2, 22, 3)))  # float64 given
    assert w.positions.dtype == np.float32 and not w.positions.flags.writeable and w.first_frame == 3
    src = np.zeros((2, 22, 3), np.float32)
    w2 = m.Window(stream="s1", first_frame=0, positions=src)
    assert src.flags.writeable, "the caller's array must stay writeable"
    assert np.shares_memory(w2.positions, src)
    with pytest.raises(ProtocolError) as info:
        m.Window(stream="s1", first_frame=0, positions=np.full((2, 22, 3), np.nan, np.float32))
    assert info.value.code is E.NON_FINITE
    with pytest.raises(ProtocolError) as info:
        m.Window(first_frame=0, positions=src)  # no stream id
    assert info.value.code is E.MISSING_FIELD
    with pytest.raises(ProtocolError) as info:
        m.OpenStream(stream="s1", source=m.Source(kind="canonical"), fps=20.0,
                     target=m.Target(kind="preset", name="tall"), style=m.Style(kind="preset", name="proud"),
                     mode="stream")
    assert info.value.code is E.MISSING_FIELD
    with pytest.raises(ProtocolError) as info:
        m.Target(kind="preset", name="tall", text="also this")
    assert info.value.code is E.BAD_FIELD
    with pytest.raises(ProtocolError):
        m.Window(stream="s1", first_frame=0, rotations=np.zeros((2, 22, 4), np.float32),
                 root=np.zeros((2, 3), np.float32))  # zero quaternions
    with pytest.raises(TypeError):
        m.Message()


def test_sequencer_stamps_with_injected_clock():
    times = iter([10.0, 10.5, 11.0])
    seq = Sequencer(clock=lambda: next(times), start=5)
    a, b = seq.stamp(m.Heartbeat()), seq.stamp(m.StatsRequest(stream="s1"))
    assert (a.seq, a.ts, b.seq, b.ts) == (5, 10.0, 6, 10.5)
    assert m.same(decode(encode(b)), b)
    with pytest.raises(ValueError):
        Sequencer(clock=lambda: float("nan")).stamp(m.Heartbeat())


def test_pub_topic_round_trip_and_mismatch():
    msg = next(x for x in EXAMPLES if x.TYPE == "frames")
    frames = encode_pub(msg)
    assert bytes(frames[0]) == b"s1\x00" == pub_topic("s1")
    assert m.same(decode_pub([bytes(f) for f in frames]), msg)
    bad = [b"s10\x00", *[bytes(f) for f in frames[1:]]]
    assert _code_pub(bad).code is E.MALFORMED
    with pytest.raises(ValueError):
        encode_pub(m.Heartbeat())
    hello = encode(EXAMPLES[0])
    assert _code_pub([b"x\x00", *hello]).code is E.UNEXPECTED_TYPE


def _code_pub(frames) -> ProtocolError:
    with pytest.raises(ProtocolError) as info:
        decode_pub(frames)
    return info.value


def test_error_reply_helpers_round_trip():
    err = _code(_window_frames(head=_head(msg_id="w-3", seq=41), desc={"dtype": "<f8"}))
    reply = error_from(err, seq=3, ts=2.0)
    assert (reply.code, reply.offending_seq, reply.stream, reply.reply_to) == ("bad_array", 41, "s1", "w-3")
    assert m.same(decode(encode(reply)), reply)
    long = ProtocolError(E.BAD_FIELD, "x\x00" * 5000, 1)
    r = error_from(long)
    assert len(r.message) <= DEFAULT_LIMITS.max_text_len and "\x00" not in r.message
    to = EXAMPLES[8]
    r2 = error_reply(E.UNKNOWN_STREAM, "no such stream", to=to, seq=1, ts=1.0)
    assert (r2.code, r2.offending_seq, r2.stream) == ("unknown_stream", to.seq, to.stream)


# ---------------------------------------------------------------------------------------------
# every error class
# ---------------------------------------------------------------------------------------------


def test_valid_hand_built_frames_decode():
    """The hand-built frames used below are valid unless changed (so each failure is the one change)."""
    msg = decode(_window_frames())
    assert msg.TYPE == "window" and msg.positions.shape == (4, 22, 3)


@pytest.mark.parametrize("frames", [
    [],
    [b"\x81"],
    [b"\xc1", _pack({})],  # 0xc1 is never used in msgpack
    [b"\x92\x01", _pack({})],  # truncated array
    [_pack(_head()) + b"\x00", _pack({})],  # trailing bytes
    [_pack([1, 2]), _pack({})],  # header not a map
    [_pack({1: 2}), _pack({})],  # non-string key
    [b"\x81\xa1a\xc7\x01\x05x", _pack({})],  # ext type
    [b"\x81\xa1a\xd6\xff\x00\x00\x00\x01", _pack({})],  # timestamp ext
    [b"\x82\xa1a\x01\xa1a\x02", _pack({})],  # duplicate key
    [b"\x81\xa1a\xa2\xff\xfe", _pack({})],  # bad UTF-8
    [_pack(_head()), b"\x81\xa1a\xc4\x01x"],  # bin in content
    [b"\x91" * 200 + b"\xc0", _pack({})],  # deep nesting
], ids=["no-frames", "one-frame", "reserved-byte", "truncated", "trailing", "list-header", "int-key", "ext",
        "timestamp", "dup-key", "utf8", "bin", "deep"])
def test_malformed(frames):
    assert _code(frames).code is E.MALFORMED


def test_garbage_bytes_and_seq_unknown():
    err = _code([b"\xde\xad\xbe\xef", b"\x00"])
    assert err.code is E.MALFORMED and err.seq is None


@pytest.mark.parametrize("version", ["2.0", "0.9", "1.9", "abc", "1", 1.0, None, "01.0"])
def test_bad_version(version):
    head = _head(version=version if version is not None else _DROP)
    err = _code(_window_frames(head=head))
    assert err.code is E.BAD_VERSION
    assert err.seq == 7 and err.stream == "s1"
    assert PROTOCOL_VERSION in err.detail


def test_hello_at_a_higher_minor_is_accepted_for_negotiation():
    frames = [_pack({"version": "1.7", "type": "hello", "seq": 0, "ts": 1.0}), _pack({"client": "future 9"})]
    assert decode(frames).client == "future 9"
    frames[0] = _pack({"version": "2.0", "type": "hello", "seq": 0, "ts": 1.0})
    assert _code(frames).code is E.BAD_VERSION


def test_unknown_and_unexpected_type():
    assert _code(_window_frames(head=_head(mtype="explode"))).code is E.UNKNOWN_TYPE
    assert _code(_window_frames(head=_head(mtype=5))).code is E.BAD_FIELD
    frames = encode(EXAMPLES[1])  # welcome
    assert _code(frames, accept=m.CLIENT_TYPES).code is E.UNEXPECTED_TYPE
    assert decode(frames, accept=m.SERVER_TYPES).TYPE == "welcome"


def test_missing_fields():
    assert _code(_window_frames(head=_head(seq=_DROP))).code is E.MISSING_FIELD
    assert _code(_window_frames(head=_head(ts=_DROP))).code is E.MISSING_FIELD
    assert _code(_window_frames(head=_head(type=_DROP))).code is E.MISSING_FIELD
    assert _code(_window_frames(head=_head(stream=_DROP))).code is E.MISSING_FIELD
    err = _code(_window_frames(content={"positions": {"buffer": 0, "dtype": "<f4", "shape": [4, 22, 3]}}))
    assert err.code is E.MISSING_FIELD and err.seq == 7
    # a nested required field
    open_frames = [bytes(f) for f in encode(EXAMPLES[2])]
    content = msgpack.unpackb(open_frames[1])
    del content["style"]["name"]
    assert _code([open_frames[0], _pack(content)]).code is E.MISSING_FIELD


def test_unknown_fields():
    assert _code(_window_frames(head=_head(extra=1))).code is E.UNKNOWN_FIELD
    body = {"first_frame": 0, "positions": {"buffer": 0, "dtype": "<f4", "shape": [4, 22, 3]}, "speed": 2}
    assert _code(_window_frames(content=body)).code is E.UNKNOWN_FIELD
    assert _code(_window_frames(desc={"order": "C"})).code is E.BAD_ARRAY
    head = _pack({"version": "1.0", "type": "heartbeat", "seq": 0, "ts": 0.0})
    assert _code([head, _pack({"x": 1})]).code is E.UNKNOWN_FIELD
    assert _code([head, _pack({b"x": 1})]).code is E.MALFORMED  # a bytes key is a bin: not allowed


@pytest.mark.parametrize("change, code", [
    ({"first_frame": -1}, E.BAD_FIELD),
    ({"first_frame": True}, E.BAD_FIELD),
    ({"first_frame": 1.0}, E.BAD_FIELD),
    ({"first_frame": 2**64 - 1}, E.BAD_FIELD),
    ({"first_frame": None}, E.BAD_FIELD),
    ({"first_frame": "0"}, E.BAD_FIELD),
], ids=["negative", "bool", "float", "uint64", "nil", "string"])
def test_bad_field_values_in_window(change, code):
    body = {"first_frame": 0, "positions": {"buffer": 0, "dtype": "<f4", "shape": [4, 22, 3]}}
    body.update(change)
    err = _code(_window_frames(content=body))
    assert err.code is code


def _open_with(mutate) -> ProtocolError:
    frames = [bytes(f) for f in encode(EXAMPLES[3])]  # stream mode, reference features, beta target
    content = msgpack.unpackb(frames[1])
    mutate(content)
    return _code([frames[0], _pack(content), *frames[2:]])


@pytest.mark.parametrize("mutate, code", [
    (lambda c: c.update(alpha="strong"), E.BAD_FIELD),
    (lambda c: c.update(alpha=2.5), E.BAD_FIELD),
    (lambda c: c.update(alpha=float("nan")), E.NON_FINITE),
    (lambda c: c.update(fps=float("inf")), E.NON_FINITE),
    (lambda c: c.update(fps=0), E.BAD_FIELD),
    (lambda c: c.update(mode="turbo"), E.BAD_FIELD),
    (lambda c: c.update(hop=None), E.MISSING_FIELD),
    (lambda c: c.update(hop=190), E.BAD_FIELD),  # hop + lookahead > 196
    (lambda c: c.update(mode="chunk"), E.BAD_FIELD),  # hop in chunk mode
    (lambda c: c["target"].update(beta=[0.5, 1.5]), E.BAD_FIELD),
    (lambda c: c["target"].update(beta=[]), E.BAD_FIELD),
    (lambda c: c["target"].update(beta=[0.5] * 33), E.TOO_LARGE),
    (lambda c: c["target"].update(text="tall"), E.BAD_FIELD),  # two kinds' fields
    (lambda c: (c["source"].update(kind="declared"), c["source"].pop("name")), E.MISSING_FIELD),
    (lambda c: c["source"].update(name="bad name!"), E.BAD_FIELD),
    (lambda c: c["source"].update(scale=-1.0), E.BAD_FIELD),
    (lambda c: c.update(caption="x" * 1025), E.TOO_LARGE),
    (lambda c: c.update(caption="bell\x07"), E.BAD_FIELD),
    (lambda c: c.update(source="canonical"), E.BAD_FIELD),
], ids=["alpha-type", "alpha-range", "alpha-nan", "fps-inf", "fps-zero", "mode", "hop-missing", "hop-range",
        "hop-in-chunk", "beta-range", "beta-empty", "beta-long", "two-kinds", "declared-no-skeleton",
        "rig-name", "scale", "caption-long", "caption-control", "struct-as-string"])
def test_bad_fields_in_open_stream(mutate, code):
    assert _open_with(mutate).code is code


def _declared_frames(names=None, parents=None, offsets=None, joint_map=None) -> list[bytes]:
    sk = declared_skeleton()
    names = list(sk.joint_names) if names is None else names
    parents = list(sk.parents) if parents is None else parents
    off = sk.offsets if offsets is None else offsets
    source = {"kind": "declared", "skeleton": {"joint_names": names, "parents": parents,
                                               "offsets": {"buffer": 0, "dtype": "<f4", "shape": list(off.shape)}}}
    if joint_map is not None:
        source["joint_map"] = joint_map
    content = {"source": source, "fps": 30.0, "target": {"kind": "preset", "name": "tall"},
               "style": {"kind": "preset", "name": "proud"}}
    return [_pack(_head("open_stream")), _pack(content), np.ascontiguousarray(off, np.float32).tobytes()]


def test_declared_skeleton_checks():
    assert decode(_declared_frames()).source.skeleton.joint_names[0] == "Joint0"
    assert _code(_declared_frames(parents=[-1, 0, 0, 4, 3])).code is E.BAD_SKELETON  # forward parent
    assert _code(_declared_frames(parents=[0, 0, 1, 2, 3])).code is E.BAD_SKELETON  # root not -1
    assert _code(_declared_frames(parents=[-1, -1, 1, 2, 3])).code is E.BAD_SKELETON  # two roots
    assert _code(_declared_frames(parents=[-1, 0, 1, 2])).code is E.BAD_SKELETON  # count
    assert _code(_declared_frames(names=["a", "a", "b", "c", "d"])).code is E.BAD_SKELETON
    assert _code(_declared_frames(joint_map={"Nope": "pelvis"})).code is E.BAD_SKELETON
    assert _code(_declared_frames(joint_map={"Joint0": "pelvis", "Joint1": "pelvis"})).code is E.BAD_SKELETON
    assert _code(_declared_frames(joint_map={"Joint0": "tail"})).code is E.BAD_FIELD
    many = 129
    err = _code(_declared_frames(names=[f"j{i}" for i in range(many)], parents=[-1, *range(many - 1)],
                                 offsets=np.zeros((many, 3), np.float32)))
    assert err.code is E.TOO_LARGE


def test_target_skeleton_must_be_canonical():
    msg = EXAMPLES[5]
    frames = [bytes(f) for f in encode(msg)]
    content = msgpack.unpackb(frames[1])
    content["target"]["skeleton"]["parents"][5] = 1
    assert _code([frames[0], _pack(content), *frames[2:]]).code is E.BAD_SKELETON


@pytest.mark.parametrize("desc, code", [
    ({"dtype": "<f8"}, E.BAD_ARRAY),
    ({"dtype": ">f4"}, E.BAD_ARRAY),
    ({"dtype": "float32"}, E.BAD_ARRAY),
    ({"shape": [4, 22, 2]}, E.BAD_ARRAY),
    ({"shape": [4, 66]}, E.BAD_ARRAY),
    ({"shape": [0, 22, 3]}, E.BAD_ARRAY),
    ({"shape": [-4, 22, 3]}, E.BAD_ARRAY),
    ({"shape": [4.0, 22, 3]}, E.BAD_ARRAY),
    ({"shape": [5, 22, 3]}, E.BAD_ARRAY),  # buffer length disagrees
    ({"shape": "4,22,3"}, E.BAD_ARRAY),
    ({"buffer": 1}, E.BAD_ARRAY),
    ({"buffer": -1}, E.BAD_ARRAY),
    ({"buffer": "0"}, E.BAD_ARRAY),
    ({"shape": [2000, 22, 3]}, E.TOO_LARGE),  # > max_frames_per_window, before looking at the buffer
], ids=["f8", "big-endian", "dtype-name", "shape", "ndim", "zero", "negative", "float-dim", "length",
        "shape-str", "buffer-missing", "buffer-neg", "buffer-str", "frames-limit"])
def test_bad_arrays(desc, code):
    assert _code(_window_frames(desc=desc)).code is code


def test_buffer_accounting():
    assert _code(_window_frames(extra_buffers=(b"\x00" * 8,))).code is E.BAD_ARRAY  # unreferenced
    arr = np.zeros((4, 3), np.float32)
    rot = np.zeros((4, 22, 4), np.float32)
    rot[..., 0] = 1
    body = {"first_frame": 0, "rotations": {"buffer": 0, "dtype": "<f4", "shape": [4, 22, 4]},
            "root": {"buffer": 0, "dtype": "<f4", "shape": [4, 3]}}
    frames = [_pack(_head()), _pack(body), rot.tobytes(), arr.tobytes()]
    assert _code(frames).code is E.BAD_ARRAY  # buffer 0 twice
    body["root"]["buffer"] = 1
    frames[1] = _pack(body)
    assert decode(frames).root.shape == (4, 3)
    body["root"]["shape"] = [3, 3]
    frames = [_pack(_head()), _pack(body), rot.tobytes(), np.zeros((3, 3), np.float32).tobytes()]
    assert _code(frames).code is E.BAD_ARRAY  # frames of rotations and root disagree


def test_window_representations():
    pos = {"buffer": 0, "dtype": "<f4", "shape": [4, 22, 3]}
    feat = {"buffer": 1, "dtype": "<f4", "shape": [4, 263]}
    frames = [_pack(_head()), _pack({"first_frame": 0, "positions": pos, "features": feat}),
              np.zeros((4, 22, 3), np.float32).tobytes(), np.zeros((4, 263), np.float32).tobytes()]
    assert _code(frames).code is E.BAD_FIELD
    assert _code([_pack(_head()), _pack({"first_frame": 0})]).code is E.BAD_FIELD


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_arrays(value):
    arr = np.zeros((4, 22, 3), np.float32)
    arr[2, 5, 1] = value
    err = _code(_window_frames(arr))
    assert err.code is E.NON_FINITE and err.seq == 7


def test_huge_values_and_bad_quaternions():
    arr = np.zeros((4, 22, 3), np.float32)
    arr[0, 0, 0] = 3e7
    assert _code(_window_frames(arr)).code is E.BAD_FIELD
    msg = next(x for x in EXAMPLES if x.TYPE == "frames")
    frames = [bytearray(f) for f in encode(msg)]
    rot = np.frombuffer(frames[5], np.float32)
    rot[:4] = (2.0, 0.0, 0.0, 0.0)  # |q| = 2
    assert _code([bytes(f) for f in frames]).code is E.BAD_FIELD


def test_frames_indices_must_be_consecutive():
    msg = next(x for x in EXAMPLES if x.TYPE == "frames")
    frames = [bytearray(f) for f in encode(msg)]
    np.frombuffer(frames[2], np.int64)[3] = 100
    assert _code([bytes(f) for f in frames]).code is E.BAD_FIELD
    frames = [bytearray(f) for f in encode(msg)]
    np.frombuffer(frames[3], np.int64)[0] = -1
    assert _code([bytes(f) for f in frames]).code is E.BAD_FIELD


def test_size_limits():
    small = Limits(max_message_bytes=70_000, max_content_bytes=4096)
    big = np.zeros((300, 22, 3), np.float32)  # 79 200 bytes
    assert _code(_window_frames(big), small).code is E.TOO_LARGE
    assert _code(_window_frames(head=_head(msg_id="x" * 600))).code is E.TOO_LARGE  # header > 512 bytes
    assert _code(_window_frames(head=_head(msg_id="x" * 65))).code is E.TOO_LARGE  # id > max_name_len
    content = {"first_frame": 0, "positions": {"buffer": 0, "dtype": "<f4", "shape": [4, 22, 3]},
               "pad": "y" * 5000}
    assert _code(_window_frames(content=content), small).code is E.TOO_LARGE  # content > 4096 bytes
    hello_head = _pack({"version": "1.0", "type": "hello", "seq": 0, "ts": 0.0})
    assert _code([hello_head, _pack({"client": "c", "capabilities": ["a"] * 300})]).code is E.TOO_LARGE
    assert _code([hello_head, _pack({"client": "c", "capabilities": {str(i): 1 for i in range(40)}})]).code is \
        E.TOO_LARGE  # map longer than max_map_len
    assert _code([hello_head, _pack({"client": "é" * 65})]).code is E.TOO_LARGE


def test_too_many_buffers():
    frames = _window_frames(extra_buffers=(b"",) * 8)
    err = _code(frames)
    assert err.code is E.TOO_MANY_BUFFERS


def test_declared_huge_shape_is_refused_without_allocating():
    tracemalloc.start()
    try:
        for shape in ([2**40, 22, 3], [1024, 2**30, 3], [2**62, 2**62, 3]):
            err = _code(_window_frames(desc={"shape": shape}))
            assert err.code is E.TOO_LARGE
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000, f"decode allocated {peak} bytes for a refused message"


def test_decoder_limits_can_be_tightened():
    tight = Limits(max_frames_per_window=2)
    assert _code(_window_frames(), tight).code is E.TOO_LARGE
    assert decode(_window_frames(np.zeros((2, 22, 3), np.float32)), tight).positions.shape[0] == 2


def test_encode_with_peer_limits_refuses_what_the_peer_would_refuse():
    msg = m.Window(stream="s1", first_frame=0, features=np.zeros((600, C.FEATURE_DIM), np.float32))
    with pytest.raises(ProtocolError) as info:
        encode(msg, Limits(max_message_bytes=300_000))
    assert info.value.code is E.TOO_LARGE
    assert len(encode(msg, DEFAULT_LIMITS)) == 3


def test_welcome_limits_round_trip_and_validation():
    msg = EXAMPLES[1].replace(limits=Limits(max_joints=64, max_frames_per_window=256))
    back = decode(encode(msg))
    assert back.limits == msg.limits
    frames = [bytes(f) for f in encode(EXAMPLES[1])]
    content = msgpack.unpackb(frames[1])
    content["limits"]["max_joints"] = 10**6
    assert _code([frames[0], _pack(content)]).code is E.BAD_FIELD
    del content["limits"]["max_joints"]
    assert _code([frames[0], _pack(content)]).code is E.MISSING_FIELD
    content["limits"]["max_joints"] = 1
    content["limits"]["max_spoons"] = 1
    assert _code([frames[0], _pack(content)]).code is E.UNKNOWN_FIELD
