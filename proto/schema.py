"""How a message is declared: one ``Field`` per wire field, with its type and its domain.

A declaration is the single source of a message's encoding, its decoding, its
validation (each rejection with its reason) and its rows in ``proto/README.md``.
"""
from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import zstandard

I63 = 2**63 - 1
REQUIRED = object()
ID_FORBIDDEN = "/*$?#"  # they would break the Zenoh key an id is part of


class WireError(ValueError):
    """A payload that is not a valid message. ``reason`` is a short, countable label."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def _dim(entry, sizes: dict[str, int]):
    """A shape entry or bound: an int, a size field's name, or a sum such as "4 + n_step"."""
    if not isinstance(entry, str):
        return entry
    return sum(int(t) if t.strip().isdigit() else sizes[t.strip()] for t in entry.split("+"))


def _is_int(raw: Any) -> bool:
    return isinstance(raw, int) and not isinstance(raw, bool)


def _range_doc(lo, hi) -> str:
    if lo is None and hi is None:
        return ""
    if hi is None:
        return f">= {lo:g}" if isinstance(lo, float) else f">= {lo}"
    return f"{lo}..{hi}"


@dataclass(frozen=True)
class Int:
    lo: int = 0
    hi: int = I63

    def load(self, raw, name, sizes):
        if not _is_int(raw):
            raise WireError("bad_field_type", name)
        if not self.lo <= raw <= self.hi:
            raise WireError("bad_field_value", f"{name} {raw} not in {self.lo}..{self.hi}")
        return raw

    def dump(self, value):
        return int(value)

    def doc(self) -> tuple[str, str]:
        return "int", (f"{self.lo}..2^63-1" if self.hi == I63 else f"{self.lo}..{self.hi}")


@dataclass(frozen=True)
class Float:
    lo: float | None = None
    hi: float | None = None

    def load(self, raw, name, sizes):
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise WireError("bad_field_type", name)
        value = float(raw)
        if not math.isfinite(value) or (self.lo is not None and value < self.lo) or \
                (self.hi is not None and value > self.hi):
            raise WireError("bad_field_value", f"{name} {value}")
        return value

    def dump(self, value):
        return float(value)

    def doc(self) -> tuple[str, str]:
        bounds = _range_doc(self.lo, self.hi)
        return "float", "finite" + (f", {bounds}" if bounds else "")


@dataclass(frozen=True)
class Bool:
    def load(self, raw, name, sizes):
        if not isinstance(raw, bool):
            raise WireError("bad_field_type", name)
        return raw

    def dump(self, value):
        return bool(value)

    def doc(self) -> tuple[str, str]:
        return "bool", ""


@dataclass(frozen=True)
class Str:
    """UTF-8 text of ``lo``..``hi`` bytes; ``ident``: also none of ``/ * $ ? #``;
    ``choices``: one of these."""

    lo: int = 0
    hi: int = 64
    ident: bool = False
    choices: tuple[str, ...] = ()

    def load(self, raw, name, sizes):
        if not isinstance(raw, str):
            raise WireError("bad_field_type", name)
        if self.choices:
            if raw not in self.choices:
                raise WireError("bad_field_value", f"{name} {raw[:40]!r}")
            return raw
        size = len(raw.encode("utf-8", "surrogatepass"))
        if not self.lo <= size <= self.hi or (self.ident and any(c in raw for c in ID_FORBIDDEN)):
            raise WireError("bad_field_value", f"{name} {raw[:40]!r}")
        return raw

    def dump(self, value):
        return str(value)

    def doc(self) -> tuple[str, str]:
        if self.choices:
            return "str", "one of " + ", ".join(f"`{c}`" for c in self.choices)
        rule = f"{self.lo}-{self.hi} bytes of UTF-8"
        return "str", rule + (", none of `/ * $ ? #`" if self.ident else "")


@dataclass(frozen=True)
class Array:
    """Raw little-endian bytes (msgpack bin), C order, of ``dtype`` and ``shape``; a shape
    entry may name a size field. ``lo``/``hi`` bound every value (after ``allow``, values
    always accepted, e.g. 255 for unknown); floats must be finite."""

    dtype: str
    shape: tuple
    lo: float | None = None
    hi: float | str | None = None
    allow: tuple = ()

    def nbytes(self, sizes) -> int:
        return int(np.prod([_dim(s, sizes) for s in self.shape])) * np.dtype(self.dtype).itemsize

    def load(self, raw, name, sizes):
        if not isinstance(raw, bytes):
            raise WireError("bad_field_type", name)
        dt, shape = np.dtype(self.dtype), tuple(_dim(s, sizes) for s in self.shape)
        if len(raw) != self.nbytes(sizes):
            raise WireError("bad_shape", f"{name}: {len(raw)} bytes for {shape} x {self.dtype}")
        a = np.frombuffer(raw, dtype=dt).reshape(shape)
        if a.size and (self.lo is not None or self.hi is not None or dt.kind == "f"):
            check = a[~np.isin(a, self.allow)] if self.allow else a
            bad = (~np.isfinite(check)).any() if dt.kind == "f" else False
            hi = None if self.hi is None else _dim(self.hi, sizes)
            if check.size and ((self.lo is not None and check.min() < self.lo) or
                               (hi is not None and check.max() > hi)):
                bad = True
            if bad:
                raise WireError("bad_field_value", name)
        return a

    def dump(self, value):
        # A view of the array's bytes, not a copy: msgpack copies them once, into the message.
        return memoryview(np.ascontiguousarray(value, self.dtype).reshape(-1).view(np.uint8))

    def doc(self) -> tuple[str, str]:
        dims = ", ".join(str(s) for s in self.shape)
        name = {"u1": "u8", "<f4": "f32", "<i8": "i64"}[self.dtype]
        bounds = _range_doc(self.lo, self.hi)
        rule = ("finite" + (f", {bounds}" if bounds else "")) if self.dtype == "<f4" else bounds
        if self.allow:
            rule += " or " + ", ".join(map(str, self.allow))
        return f"bin `{name}` ({dims})", rule


CODECS = ("raw", "zstd")
_contexts = threading.local()  # zstd's contexts, one per thread: they are not thread-safe


def _zstd(level: int) -> tuple[zstandard.ZstdCompressor, zstandard.ZstdDecompressor]:
    pairs = _contexts.__dict__  # this thread's, by level
    if level not in pairs:
        pairs[level] = (zstandard.ZstdCompressor(level=level, write_checksum=True),
                        zstandard.ZstdDecompressor())
    return pairs[level]


@dataclass(frozen=True)
class Encoded:
    """An ``array`` in the codec that the field ``codec`` (declared before it) names:
    ``raw``, its bytes as Array's; ``zstd``, one zstd frame (RFC 8878) whose header declares
    the array's size in bytes as its content size. That size is checked before anything is
    decompressed: a small payload that would inflate past it (a bomb) allocates nothing.
    This side writes ``writes``, zstd at ``level`` with a content checksum."""

    array: Array
    codec: str
    writes: str
    level: int = 1

    def load(self, raw, name, sizes):
        if sizes[self.codec] == "raw":
            return self.array.load(raw, name, sizes)
        if not isinstance(raw, bytes):
            raise WireError("bad_field_type", name)
        size = self.array.nbytes(sizes)
        try:
            declared = zstandard.frame_content_size(raw)
        except zstandard.ZstdError:
            raise WireError("bad_field_value", f"{name}: no zstd frame header") from None
        if declared == -1:
            raise WireError("bad_field_value", f"{name}: the zstd frame declares no content size")
        if declared != size:
            raise WireError("bad_shape", f"{name}: a zstd frame of {declared} bytes for {size}")
        try:
            data = _zstd(self.level)[1].decompress(raw, max_output_size=size, allow_extra_data=False)
        except zstandard.ZstdError as exc:
            raise WireError("bad_field_value", f"{name}: {exc}") from None
        return self.array.load(data, name, sizes)

    def dump(self, value):
        raw = self.array.dump(value)
        return raw if self.writes == "raw" else _zstd(self.level)[0].compress(raw)

    def doc(self) -> tuple[str, str]:
        wire, rule = self.array.doc()
        return f"{wire} as `{self.codec}` writes it", rule


def _check_key(key, name: str) -> None:
    if not isinstance(key, str) or not 1 <= len(key.encode("utf-8", "surrogatepass")) <= 64:
        raise WireError("bad_field_type", name)


@dataclass(frozen=True)
class Counts:
    """A map of str keys (1-64 bytes) to non-negative ints; ``nested``: to such maps."""

    nested: bool = False

    def load(self, raw, name, sizes):
        if not isinstance(raw, dict):
            raise WireError("bad_field_type", name)
        for k, v in raw.items():
            _check_key(k, name)
            if self.nested and not isinstance(v, dict):
                raise WireError("bad_field_type", name)
            for x, y in (v.items() if self.nested else [(k, v)]):
                _check_key(x, name)
                if not _is_int(y):
                    raise WireError("bad_field_type", name)
                if y < 0:
                    raise WireError("bad_field_value", name)
        return raw

    def dump(self, value):
        return dict(value)

    def doc(self) -> tuple[str, str]:
        return ("map str → map str → int" if self.nested else "map str → int"), "ints >= 0"


@dataclass(frozen=True)
class Field:
    """One wire field: its name, what it holds, its meaning (the README's words) and, where
    the dataclass may omit it, a default. ``computed``: a value the message does not store
    (a count such as ``n``, the codec its frames are written in), computed from the message
    on encoding and checked first on decoding, so the other fields' kinds see it."""

    name: str
    kind: Any
    doc: str
    default: Any = None  # REQUIRED: the dataclass must be given it
    computed: Callable | None = None

    def __post_init__(self) -> None:
        if self.default is None:
            object.__setattr__(self, "default", REQUIRED)


def build(class_name: str, type_name: str, version: int, max_bytes: int, doc: str,
          fields: list[Field], methods: dict | None = None, older: dict | None = None):
    """The message class: a dataclass of the stored fields, with its wire declaration.
    ``older``: the earlier versions a receiver still accepts, each with the values that it
    reads for the fields that version lacks."""
    stored = [f for f in fields if f.computed is None]
    specs = []
    for f in stored:
        default = f.default
        if isinstance(default, (dict, list)):
            specs.append((f.name, Any, dataclasses.field(default_factory=lambda d=default: type(d)(d))))
        elif default is not REQUIRED:
            specs.append((f.name, Any, dataclasses.field(default=default)))
        else:
            specs.append((f.name, Any))
    cls = dataclasses.make_dataclass(class_name, specs, namespace=dict(methods or {}))
    cls.__doc__ = doc
    cls.TYPE, cls.VERSION, cls.MAX_BYTES, cls.FIELDS = type_name, version, max_bytes, tuple(fields)
    cls.OLDER = dict(older or {})
    return cls


def to_wire(msg) -> dict:
    out = {}
    for f in msg.FIELDS:
        value = f.computed(msg) if f.computed is not None else getattr(msg, f.name)
        out[f.name] = f.kind.dump(value)
    return out


def from_wire(cls, d: dict):
    """Check every field of ``d`` against ``cls``'s declaration and build the message."""
    sizes: dict[str, Any] = {}
    for f in cls.FIELDS:
        if f.computed is not None:
            sizes[f.name] = f.kind.load(d.get(f.name), f.name, sizes)
    values = {f.name: f.kind.load(d.get(f.name), f.name, sizes)
              for f in cls.FIELDS if f.computed is None}
    return cls(**values)
