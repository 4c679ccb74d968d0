"""The field-spec framework of the wire protocol: field specs, validation helpers and the base message.

Each field of a protocol struct carries a ``Spec`` in its dataclass metadata that says its wire type,
range, enum values, string kind or array dtype and shape (``Str``, ``Int``, ``Float``, ``Bool``,
``Opt``, ``Seq``, ``Map``, ``Array``, ``Struct``, ``LimitsSpec``; declared with ``spec`` or
``header``). ``WireStruct`` uses the same specs to validate a struct built in Python
(``__post_init__``, against the protocol ceilings), to convert it to msgpack-able content plus raw
array buffers (``to_wire_content``), and to rebuild it from decoded content while enforcing a peer's
``Limits`` before any array is made (``from_wire_content``, used only by ``codec.decode``). ``Message`` is the
base of every message: the header fields and the stream-id rule. Every violation raises
``ProtocolError`` with its error code. Arrays are contiguous, little-endian, read-only numpy views.
The message catalogue built on this is ``protocol/messages.py``.

Size: every field-spec kind with its encode, decode and validation (about 560 lines), kept together so
that the wire's value rules are read in one place.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from morphostyle.errors import ConfigError
from morphostyle.protocol import constants as C
from morphostyle.protocol.errors import ErrorCode, ProtocolError
from morphostyle.protocol.limits import LIMIT_CEILINGS, Limits
from morphostyle.protocol.version import PROTOCOL_VERSION, parse_version

E = ErrorCode
INT64_MAX = 2**63 - 1
TS_MAX = 1.0e12  # seconds; bound on timestamps and durations


def fail(code: ErrorCode, path: str, text: str) -> None:
    """Raise ``ProtocolError(code, "path: text")``."""
    raise ProtocolError(code, f"{path}: {text}")


class DecodeContext:
    """State of one ``decode``: the peer's limits, the raw array buffers and which ones are used."""

    __slots__ = ("limits", "buffers", "used")

    def __init__(self, limits: Limits, buffers: list[memoryview]) -> None:
        self.limits = limits
        self.buffers = buffers
        self.used = [False] * len(buffers)


class EncodeContext:
    """State of one ``encode``: the array buffers collected so far (flat byte views, not copies)."""

    __slots__ = ("buffers",)

    def __init__(self) -> None:
        self.buffers: list[memoryview] = []


# ----------------------------------------------------------------------------------------------
# Field specs
# ----------------------------------------------------------------------------------------------


class Spec:
    """How one field looks on the wire and in Python."""

    def check(self, value: Any, limits: Limits, path: str) -> Any:
        """Validate a Python-side value; return it normalized (tuples, floats, read-only arrays)."""
        raise NotImplementedError

    def from_wire(self, raw: Any, ctx: DecodeContext, path: str) -> Any:
        return self.check(raw, ctx.limits, path)

    def to_wire(self, value: Any, ctx: EncodeContext) -> Any:
        return value

    def describe(self) -> str:
        raise NotImplementedError


ID_RE = re.compile(r"^[A-Za-z0-9_.:\-]+$")
_NAME_BAD_RE = re.compile(r"[\x00-\x1f\x7f]")
_TEXT_BAD_RE = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")  # tab and newline allowed in text


class Str(Spec):
    """A string of one kind: ``id`` (``[A-Za-z0-9_.:-]+``), ``name`` (no control characters),
    ``text`` (tab and newline allowed), ``version`` (``MAJOR.MINOR``) or an enum (``choices``)."""

    def __init__(self, kind: str = "name", choices: tuple[str, ...] | None = None, alias: str = "") -> None:
        self.kind = "enum" if choices is not None else kind
        self.alias = alias  # how SPEC.md names a long enum
        self.choices = frozenset(choices) if choices is not None else None
        self.ordered = tuple(choices) if choices is not None else ()
        self.limit_attr = "max_text_len" if kind == "text" else "max_name_len"

    def check(self, value: Any, limits: Limits, path: str) -> str:
        if type(value) is not str:
            fail(E.BAD_FIELD, path, f"expected a string, got {type(value).__name__}")
        if self.choices is not None:
            if value not in self.choices:
                fail(E.BAD_FIELD, path, f"{value[:64]!r} is not one of {', '.join(self.ordered)}")
            return value
        n = len(value)
        if n > getattr(limits, self.limit_attr):
            fail(E.TOO_LARGE, path, f"{n} characters > {self.limit_attr} = {getattr(limits, self.limit_attr)}")
        if self.kind == "text":
            if _TEXT_BAD_RE.search(value):
                fail(E.BAD_FIELD, path, "control characters other than tab and newline")
            return value
        if n == 0:
            fail(E.BAD_FIELD, path, "empty string")
        if self.kind == "id" and not ID_RE.match(value):
            fail(E.BAD_FIELD, path, f"{value[:64]!r} is not an id ([A-Za-z0-9_.:-]+)")
        elif self.kind == "name" and _NAME_BAD_RE.search(value):
            fail(E.BAD_FIELD, path, "control characters in a name")
        elif self.kind == "version" and parse_version(value) is None:
            fail(E.BAD_VERSION, path, f"{value[:16]!r} is not MAJOR.MINOR")
        return value

    def describe(self) -> str:
        if self.alias:
            return self.alias
        return f"enum({', '.join(self.ordered)})" if self.kind == "enum" else self.kind


class Int(Spec):
    def __init__(self, lo: int, hi: int) -> None:
        self.lo, self.hi = lo, hi

    def check(self, value: Any, limits: Limits, path: str) -> int:
        if type(value) is not int:
            if isinstance(value, np.integer):
                value = int(value)
            else:
                fail(E.BAD_FIELD, path, f"expected an integer, got {type(value).__name__}")
        if not self.lo <= value <= self.hi:
            fail(E.BAD_FIELD, path, f"{value} outside [{self.lo}, {self.hi}]")
        return value

    def describe(self) -> str:
        return "int"


class Float(Spec):
    def __init__(self, lo: float, hi: float, *, lo_open: bool = False) -> None:
        self.lo, self.hi, self.lo_open = lo, hi, lo_open

    def check(self, value: Any, limits: Limits, path: str) -> float:
        t = type(value)
        if t is not float:
            if t is int or (isinstance(value, (np.floating, np.integer)) and not isinstance(value, np.bool_)):
                value = float(value)
            else:
                fail(E.BAD_FIELD, path, f"expected a number, got {t.__name__}")
        if value != value or value in (float("inf"), float("-inf")):
            fail(E.NON_FINITE, path, f"{value} is not finite")
        if value > self.hi or value < self.lo or (self.lo_open and value == self.lo):
            fail(E.BAD_FIELD, path, f"{value} outside {'(' if self.lo_open else '['}{self.lo}, {self.hi}]")
        return value

    def describe(self) -> str:
        return "float"


class Bool(Spec):
    def check(self, value: Any, limits: Limits, path: str) -> bool:
        if type(value) is not bool:
            if isinstance(value, np.bool_):
                return bool(value)
            fail(E.BAD_FIELD, path, f"expected a boolean, got {type(value).__name__}")
        return value

    def describe(self) -> str:
        return "bool"


class Opt(Spec):
    """The inner spec or None (absent on the wire)."""

    def __init__(self, inner: Spec) -> None:
        self.inner = inner

    def check(self, value: Any, limits: Limits, path: str) -> Any:
        return None if value is None else self.inner.check(value, limits, path)

    def from_wire(self, raw: Any, ctx: DecodeContext, path: str) -> Any:
        return None if raw is None else self.inner.from_wire(raw, ctx, path)

    def to_wire(self, value: Any, ctx: EncodeContext) -> Any:
        return None if value is None else self.inner.to_wire(value, ctx)

    def describe(self) -> str:
        return self.inner.describe()


class Seq(Spec):
    """A list (a tuple in Python) of at most ``max_n`` items or the limit ``max_attr``."""

    def __init__(self, item: Spec, *, max_attr: str = "max_list_len", max_n: int | None = None,
                 min_len: int = 0) -> None:
        self.item, self.max_attr, self.max_n, self.min_len = item, max_attr, max_n, min_len

    def _len_ok(self, n: int, limits: Limits, path: str) -> None:
        cap = getattr(limits, self.max_attr) if self.max_n is None else self.max_n
        if n > cap:
            fail(E.TOO_LARGE, path, f"{n} items > {self.max_attr if self.max_n is None else 'maximum'} {cap}")
        if n < self.min_len:
            fail(E.BAD_FIELD, path, f"{n} items, at least {self.min_len} needed")

    def check(self, value: Any, limits: Limits, path: str) -> tuple:
        if not isinstance(value, (list, tuple)):
            fail(E.BAD_FIELD, path, f"expected a list, got {type(value).__name__}")
        self._len_ok(len(value), limits, path)
        return tuple(self.item.check(v, limits, f"{path}[{i}]") for i, v in enumerate(value))

    def from_wire(self, raw: Any, ctx: DecodeContext, path: str) -> tuple:
        if type(raw) is not list:
            fail(E.BAD_FIELD, path, f"expected a list, got {type(raw).__name__}")
        self._len_ok(len(raw), ctx.limits, path)
        return tuple(self.item.from_wire(v, ctx, f"{path}[{i}]") for i, v in enumerate(raw))

    def to_wire(self, value: Any, ctx: EncodeContext) -> list:
        return [self.item.to_wire(v, ctx) for v in value]

    def describe(self) -> str:
        return f"list[{self.item.describe()}]"


class Map(Spec):
    """A map from strings of ``key``'s kind to values of ``value``'s spec, at most ``max_n`` entries."""

    def __init__(self, key: Str, value: Spec, max_n: int) -> None:
        self.key, self.value, self.max_n = key, value, max_n

    def check(self, value: Any, limits: Limits, path: str) -> dict:
        if not isinstance(value, dict):
            fail(E.BAD_FIELD, path, f"expected a map, got {type(value).__name__}")
        if len(value) > self.max_n:
            fail(E.TOO_LARGE, path, f"{len(value)} entries > {self.max_n}")
        out = {}
        for k, v in value.items():
            k = self.key.check(k, limits, f"{path} key")
            out[k] = self.value.check(v, limits, f"{path}[{k!r}]")
        return out

    def from_wire(self, raw: Any, ctx: DecodeContext, path: str) -> dict:
        if type(raw) is not dict:
            fail(E.BAD_FIELD, path, f"expected a map, got {type(raw).__name__}")
        return self.check(raw, ctx.limits, path)

    def to_wire(self, value: Any, ctx: EncodeContext) -> dict:
        return dict(value)

    def describe(self) -> str:
        return f"map[{self.key.describe()}, {self.value.describe()}]"


# Symbolic array dimensions and the limit that bounds each (all symbolic dimensions are >= 1).
DIM_LIMITS: dict[str, str] = {
    "F": "max_frames_per_window",  # frames of a window
    "N": "max_frames_per_window",  # frames of a frames message
    "R": "max_reference_frames",  # frames of a style reference motion
    "J": "max_joints",  # joints of the source skeleton
}


class Array(Spec):
    """A raw array buffer: ``dtype`` (``<f4`` or ``<i8``), ``shape`` with ints and ``DIM_LIMITS`` symbols.

    Floats must be finite and within ``MAX_COORD`` in absolute value; with ``unit_quat`` the last
    axis holds quaternions (w, x, y, z) of norm 1 within ``QUAT_NORM_TOL``; ints must be >= ``lo``.
    """

    def __init__(self, dtype: str, shape: tuple[int | str, ...], *, unit_quat: bool = False,
                 lo: int = 0) -> None:
        self.dtype_str = dtype
        self.dtype = np.dtype(dtype)
        self.shape = shape
        self.unit_quat = unit_quat
        self.lo = lo
        self.is_float = self.dtype.kind == "f"

    def _dims_ok(self, shape: tuple[int, ...], limits: Limits, path: str) -> None:
        if len(shape) != len(self.shape):
            fail(E.BAD_ARRAY, path, f"shape {list(shape)} has {len(shape)} axes, {len(self.shape)} expected "
                  f"({self.describe()})")
        for axis, (got, want) in enumerate(zip(shape, self.shape, strict=True)):
            if type(got) is not int:
                fail(E.BAD_ARRAY, path, f"axis {axis} size is {type(got).__name__}, not an integer")
            if isinstance(want, int):
                if got != want:
                    fail(E.BAD_ARRAY, path, f"axis {axis} has size {got}, {want} expected ({self.describe()})")
            else:
                if got < 1:
                    fail(E.BAD_ARRAY, path, f"axis {axis} ({want}) has size {got} < 1")
                cap = getattr(limits, DIM_LIMITS[want])
                if got > cap:
                    fail(E.TOO_LARGE, path, f"axis {axis} ({want}) has size {got} > {DIM_LIMITS[want]} = {cap}")

    def _values_ok(self, arr: np.ndarray, path: str) -> None:
        lo, hi = arr.min(), arr.max()
        if self.is_float:
            lo, hi = float(lo), float(hi)
            if not (np.isfinite(lo) and np.isfinite(hi)):  # min/max propagate NaN
                fail(E.NON_FINITE, path, "NaN or infinite values")
            if max(-lo, hi) > C.MAX_COORD:
                fail(E.BAD_FIELD, path, f"values beyond +-{C.MAX_COORD:g}")
            if self.unit_quat:
                n2 = np.einsum("...i,...i->...", arr, arr, dtype=np.float64)
                if n2.min() < (1 - C.QUAT_NORM_TOL) ** 2 or n2.max() > (1 + C.QUAT_NORM_TOL) ** 2:
                    fail(E.BAD_FIELD, path, f"quaternion norms outside 1 +- {C.QUAT_NORM_TOL}")
        elif int(lo) < self.lo:
            fail(E.BAD_FIELD, path, f"value {int(lo)} < {self.lo}")

    def check(self, value: Any, limits: Limits, path: str) -> np.ndarray:
        if isinstance(value, np.ndarray) and value.dtype == self.dtype and value.flags.c_contiguous:
            arr = value
        else:
            try:
                src = np.asarray(value)
                if src.dtype.kind not in ("fiu" if self.is_float else "iu"):
                    fail(E.BAD_ARRAY, path, f"dtype {src.dtype} cannot become {self.dtype_str}")
                arr = np.ascontiguousarray(src, dtype=self.dtype)
            except (TypeError, ValueError) as exc:
                raise ProtocolError(E.BAD_ARRAY, f"{path}: not an array ({exc})") from None
        self._dims_ok(arr.shape, limits, path)
        self._values_ok(arr, path)
        if arr.flags.writeable:
            arr = arr.view()
            arr.flags.writeable = False
        return arr

    def from_wire(self, raw: Any, ctx: DecodeContext, path: str) -> np.ndarray:
        if type(raw) is not dict or raw.keys() != {"buffer", "dtype", "shape"}:
            fail(E.BAD_ARRAY, path, "an array is a map with exactly buffer, dtype and shape")
        index, dtype, shape = raw["buffer"], raw["dtype"], raw["shape"]
        if type(index) is not int or not 0 <= index < len(ctx.buffers):
            fail(E.BAD_ARRAY, path, f"buffer {index!r} does not exist ({len(ctx.buffers)} buffers sent)")
        if ctx.used[index]:
            fail(E.BAD_ARRAY, path, f"buffer {index} is referenced twice")
        if dtype != self.dtype_str:
            fail(E.BAD_ARRAY, path, f"dtype {str(dtype)[:16]!r}, {self.dtype_str!r} required")
        if type(shape) is not list:
            fail(E.BAD_ARRAY, path, "shape is not a list")
        self._dims_ok(tuple(shape), ctx.limits, path)  # bounded by the limits before anything is made
        nbytes = self.dtype.itemsize
        for n in shape:
            nbytes *= n
        buf = ctx.buffers[index]
        if buf.nbytes != nbytes:
            fail(E.BAD_ARRAY, path, f"shape {shape} x {self.dtype.itemsize} bytes = {nbytes} bytes, "
                  f"buffer {index} has {buf.nbytes}")
        ctx.used[index] = True
        arr = np.frombuffer(buf, dtype=self.dtype).reshape(shape)  # a view on the received buffer
        arr.flags.writeable = False
        self._values_ok(arr, path)
        return arr

    def to_wire(self, value: np.ndarray, ctx: EncodeContext) -> dict:
        ctx.buffers.append(memoryview(value).cast("B"))  # the array's own memory: no copy
        return {"buffer": len(ctx.buffers) - 1, "dtype": self.dtype_str, "shape": list(value.shape)}

    def describe(self) -> str:
        return f"array {self.dtype_str} ({', '.join(str(d) for d in self.shape)})"


class Struct(Spec):
    """A nested struct (a ``WireStruct`` subclass)."""

    def __init__(self, cls: type[WireStruct]) -> None:
        self.cls = cls

    def check(self, value: Any, limits: Limits, path: str) -> Any:
        if not isinstance(value, self.cls):
            fail(E.BAD_FIELD, path, f"expected a {self.cls.__name__}, got {type(value).__name__}")
        return value

    def from_wire(self, raw: Any, ctx: DecodeContext, path: str) -> Any:
        return self.cls.from_wire_content(raw, ctx, path)

    def to_wire(self, value: Any, ctx: EncodeContext) -> dict:
        return value.to_wire_content(ctx)

    def describe(self) -> str:
        return self.cls.__name__


class LimitsSpec(Spec):
    """The ``Limits`` of ``welcome``: a map with every limit's name and an integer value."""

    def check(self, value: Any, limits: Limits, path: str) -> Limits:
        if not isinstance(value, Limits):
            fail(E.BAD_FIELD, path, f"expected Limits, got {type(value).__name__}")
        return value

    def from_wire(self, raw: Any, ctx: DecodeContext, path: str) -> Limits:
        names = {f.name for f in fields(Limits)}
        if type(raw) is not dict:
            fail(E.BAD_FIELD, path, "expected a map")
        for k in raw:
            if k not in names:
                fail(E.UNKNOWN_FIELD, path, f"unknown limit {str(k)[:64]!r}")
        for k in names:
            if k not in raw:
                fail(E.MISSING_FIELD, path, f"limit {k} missing")
        try:
            return Limits(**raw)
        except ConfigError as exc:
            raise ProtocolError(E.BAD_FIELD, f"{path}: {exc}") from None

    def to_wire(self, value: Limits, ctx: EncodeContext) -> dict:
        return value.as_dict()

    def describe(self) -> str:
        return "Limits"


def spec(s: Spec, default: Any = MISSING) -> Any:
    """A dataclass field with its wire spec (no default: required on the wire)."""
    return field(default=default, metadata={"spec": s})


def header(s: Spec, default: Any) -> Any:
    return field(default=default, metadata={"spec": s, "header": True})


# ----------------------------------------------------------------------------------------------
# Structs: validation and wire conversion
# ----------------------------------------------------------------------------------------------

_SPECS: dict[type, tuple[tuple[tuple[str, Spec, bool, Any], ...], tuple[tuple[str, Spec, bool, Any], ...]]] = {}


def specs_of(cls: type) -> tuple[tuple[tuple[str, Spec, bool, Any], ...], tuple[tuple[str, Spec, bool, Any], ...]]:
    """(header fields, content fields) of a struct class: (name, spec, required, default) each."""
    got = _SPECS.get(cls)
    if got is None:
        head, body = [], []
        for f in fields(cls):
            if "spec" not in f.metadata:
                continue
            row = (f.name, f.metadata["spec"], f.default is MISSING, f.default)
            (head if f.metadata.get("header") else body).append(row)
        got = _SPECS[cls] = (tuple(head), tuple(body))
    return got


class WireStruct:
    """Base of messages and nested structs: field validation and wire conversion (deep equality: ``messages.same``)."""

    WIRE_NAME: ClassVar[str] = ""

    def __post_init__(self) -> None:
        head, body = specs_of(type(self))
        name = self.WIRE_NAME or type(self).__name__
        for fname, s, _, _ in head + body:
            object.__setattr__(self, fname, s.check(getattr(self, fname), LIMIT_CEILINGS, f"{name}.{fname}"))
        self.validate()

    def validate(self) -> None:
        """Cross-field rules (override); raise ``ProtocolError``."""

    @classmethod
    def from_wire_content(cls, raw: Any, ctx: DecodeContext, path: str, given: dict[str, Any] | None = None) -> Any:
        """The struct of decoded content ``raw`` (``given``: fields already decoded, e.g. the header)."""
        if type(raw) is not dict:
            fail(E.BAD_FIELD, path, f"expected a map, got {type(raw).__name__}")
        _, body = specs_of(cls)
        if len(raw) > len(body) or any(k not in _field_names(cls) for k in raw):
            extra = [str(k)[:64] for k in raw if k not in _field_names(cls)]
            fail(E.UNKNOWN_FIELD, path, f"unknown field(s) {', '.join(map(repr, extra[:4]))}")
        obj = object.__new__(cls)
        setter = object.__setattr__
        for k, v in (given or {}).items():
            setter(obj, k, v)
        for fname, s, required, default in body:
            if fname in raw:
                setter(obj, fname, s.from_wire(raw[fname], ctx, f"{path}.{fname}"))
            elif required:
                fail(E.MISSING_FIELD, path, f"required field {fname!r} missing")
            else:
                setter(obj, fname, default)
        obj.validate()
        return obj

    def to_wire_content(self, ctx: EncodeContext) -> dict[str, Any]:
        """The msgpack-able content map; arrays go to ``ctx.buffers``."""
        out = {}
        for fname, s, _, _ in specs_of(type(self))[1]:
            value = getattr(self, fname)
            if value is not None:
                out[fname] = s.to_wire(value, ctx)
        return out

    def replace(self, **changes: Any) -> Any:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


_NAMES: dict[type, frozenset[str]] = {}


def _field_names(cls: type) -> frozenset[str]:
    got = _NAMES.get(cls)
    if got is None:
        got = _NAMES[cls] = frozenset(row[0] for row in specs_of(cls)[1])
    return got


def kind_rule(obj: Any, path: str, needs: dict[str, tuple[str, ...]],
              allowed: dict[str, tuple[str, ...]] | None = None) -> None:
    """Per ``kind``: the fields in ``needs[kind]`` are required, those in ``allowed[kind]`` optional,
    and every other kind-dependent field must be absent."""
    allowed = allowed or {}
    kind_fields = {f for fs in (*needs.values(), *allowed.values()) for f in fs}
    wanted, ok = needs[obj.kind], allowed.get(obj.kind, ())
    for fname in sorted(kind_fields):
        present = getattr(obj, fname) is not None
        if fname in wanted and not present:
            fail(E.MISSING_FIELD, path, f"kind {obj.kind!r} requires {fname!r}")
        if present and fname not in wanted and fname not in ok:
            fail(E.BAD_FIELD, path, f"{fname!r} is not allowed with kind {obj.kind!r}")


wire_dataclass = dataclass(frozen=True, eq=False, kw_only=True)  # how every struct and message is declared


# ----------------------------------------------------------------------------------------------
# The base message
# ----------------------------------------------------------------------------------------------

DIRECTIONS = ("c2s", "s2c", "both")
STREAM_RULES = ("required", "optional", "none")


@wire_dataclass
class Message(WireStruct):
    """Base of all messages: the header fields (SPEC.md section 4); ``TYPE`` is the wire type."""

    TYPE: ClassVar[str] = ""
    DIRECTION: ClassVar[str] = "both"  # c2s: client to server, s2c: server to client, both
    STREAM: ClassVar[str] = "none"  # whether the header's stream id is required, optional or absent

    version: str = header(Str("version"), PROTOCOL_VERSION)
    stream: str | None = header(Opt(Str("id")), None)
    seq: int = header(Int(0, INT64_MAX), 0)
    ts: float = header(Float(0.0, TS_MAX), 0.0)
    msg_id: str | None = header(Opt(Str("id")), None)
    reply_to: str | None = header(Opt(Str("id")), None)

    def __post_init__(self) -> None:
        if not self.TYPE:
            raise TypeError("Message is abstract; use one of MESSAGE_TYPES")
        super().__post_init__()

    def validate(self) -> None:
        if self.STREAM == "required" and self.stream is None:
            fail(E.MISSING_FIELD, self.TYPE, "the header needs a stream id")
        if self.STREAM == "none" and self.stream is not None:
            fail(E.BAD_FIELD, self.TYPE, "the header must not carry a stream id")


