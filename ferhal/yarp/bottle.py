"""YARP bottles in their binary form (docs/YARP.md, "Bottles"): a pure encoder and a bounded decoder.

Python values map onto bottle items: ``int`` -> INT32 (INT64 when it does not fit), ``float`` ->
FLOAT64, ``str`` -> STRING, ``bytes`` -> BLOB, :class:`Vocab` -> VOCAB32, ``list``/``tuple`` ->
a nested list. Decoding gives the same types back; every length read is checked against the bytes
that are there and against limits, so garbage is a :class:`BottleError`, never a huge allocation.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from ferhal.errors import FerhalError

# YARP 3.x tags (src/libYARP_os/src/yarp/os/Bottle.h)
INT8, INT16, INT32, INT64 = 32, 64, 1, 17
VOCAB32, FLOAT32, FLOAT64, STRING, BLOB, LIST = 9, 128, 10, 4, 12, 256
#: YARP 4 renumbered the floats and added a 64-bit vocab; accepted when decoding
Y4_FLOAT32, Y4_FLOAT64, Y4_VOCAB64 = 10, 20, 18

#: decoder limits (a face driver exchanges a few short strings; these leave room for other stacks)
MAX_BOTTLE_BYTES = 1 << 20
MAX_ITEMS = 4096
MAX_DEPTH = 16


class BottleError(FerhalError, ValueError):
    """Bytes that are not a valid bottle, or a value that cannot be one."""


@dataclass(frozen=True)
class Vocab:
    """A YARP vocab (``[ok]``, ``[fail]``): up to 4 characters packed in an int32, first character lowest."""

    text: str

    def __post_init__(self) -> None:
        if not 1 <= len(self.text) <= 4 or not all(0 < ord(c) < 128 for c in self.text):
            raise BottleError(f"vocab {self.text!r}: must be 1 to 4 ASCII characters")

    def to_int(self) -> int:
        """The vocab's int32 value (``ok`` -> 0x6B6F)."""
        return int.from_bytes(self.text.encode("ascii").ljust(4, b"\0"), "little", signed=True)

    @classmethod
    def from_int(cls, value: int) -> Vocab:
        """The vocab an int32 encodes (trailing zero bytes dropped)."""
        raw = (value & 0xFFFFFFFF).to_bytes(4, "little").rstrip(b"\0")
        if not raw or b"\0" in raw or any(b >= 128 for b in raw):
            raise BottleError(f"vocab 0x{value & 0xFFFFFFFF:08x} is not 1 to 4 ASCII characters")
        return cls(raw.decode("ascii"))

    def __str__(self) -> str:
        return f"[{self.text}]"


Item = int | float | str | bytes | Vocab | list["Item"]

_I32 = struct.Struct("<i")
_I64 = struct.Struct("<q")
_F64 = struct.Struct("<d")


def _tag(value: object) -> int:
    if isinstance(value, bool):
        raise BottleError(f"{value!r}: booleans have no bottle type (use 0/1 or a vocab)")
    if isinstance(value, Vocab):
        return VOCAB32
    if isinstance(value, int):
        if -(1 << 31) <= value < (1 << 31):
            return INT32
        if -(1 << 63) <= value < (1 << 63):
            return INT64
        raise BottleError(f"integer {value} does not fit in 64 bits")
    if isinstance(value, float):
        return FLOAT64
    if isinstance(value, str):
        return STRING
    if isinstance(value, bytes | bytearray):
        return BLOB
    if isinstance(value, list | tuple):
        return LIST
    raise BottleError(f"{value!r} ({type(value).__name__}) has no bottle type")


def _payload(tag: int, value: object, out: bytearray, depth: int) -> None:
    if tag == INT32:
        out += _I32.pack(value)  # type: ignore[arg-type]
    elif tag == INT64:
        out += _I64.pack(value)  # type: ignore[arg-type]
    elif tag == VOCAB32:
        out += _I32.pack(value.to_int())  # type: ignore[attr-defined]
    elif tag == FLOAT64:
        out += _F64.pack(value)  # type: ignore[arg-type]
    elif tag == STRING:
        try:
            data = value.encode("utf-8")  # type: ignore[attr-defined]
        except UnicodeEncodeError:
            raise BottleError(f"string {value!r} cannot be sent: it is not valid Unicode (a lone surrogate)") from None
        out += _I32.pack(len(data)) + data
    elif tag == BLOB:
        out += _I32.pack(len(value)) + bytes(value)  # type: ignore[arg-type, call-overload]
    else:
        _list(value, out, depth + 1)  # type: ignore[arg-type]


def _list(items: Sequence[object], out: bytearray, depth: int) -> None:
    if depth > MAX_DEPTH:
        raise BottleError(f"bottle nested deeper than {MAX_DEPTH} lists")
    tags = [_tag(v) for v in items]
    same = tags[0] if tags and len(set(tags)) == 1 and tags[0] != LIST else 0
    out += _I32.pack(LIST + same) + _I32.pack(len(items))
    for tag, value in zip(tags, items, strict=True):
        if not same and tag != LIST:  # a nested list's own header (256 + its type) is its tag
            out += _I32.pack(tag)
        _payload(tag, value, out, depth)


def encode(items: Sequence[Item]) -> bytes:
    """The binary bottle for ``items`` (a list; one-type lists are sent specialised, as YARP does)."""
    if not isinstance(items, list | tuple):
        raise BottleError(f"a bottle is a list of items, not {type(items).__name__}")
    out = bytearray()
    _list(items, out, 1)
    return bytes(out)


class _Reader:
    """Bytes in, with a budget: from a buffer (``data``) or from a stream (``read(n)`` gives exactly n bytes)."""

    def __init__(self, data: bytes | None = None, read: Callable[[int], bytes] | None = None,
                 budget: int = MAX_BOTTLE_BYTES) -> None:
        self.data = data
        self.read = read
        self.pos = 0
        self.budget = len(data) if data is not None else budget

    def take(self, n: int, what: str) -> bytes:
        if n < 0 or self.pos + n > self.budget:
            left = self.budget - self.pos
            raise BottleError(f"bottle truncated: {what} needs {n} bytes at offset {self.pos}, {left} left")
        if self.data is not None:
            chunk = self.data[self.pos:self.pos + n]
        else:
            assert self.read is not None
            chunk = self.read(n)
        self.pos += n
        return chunk

    def i32(self, what: str) -> int:
        return int(_I32.unpack(self.take(4, what))[0])

    def length(self, what: str, unit: int = 1) -> int:
        n = self.i32(what)
        left = self.budget - self.pos
        if n < 0 or n * unit > left:
            raise BottleError(f"bottle {what} {n} is impossible: at most {left} bytes left at offset {self.pos}")
        return n


def _item(r: _Reader, tag: int, depth: int, *, yarp4: bool) -> Item:
    if tag & LIST:
        if tag & ~(LIST | 0xFF):
            raise BottleError(f"bad bottle tag {tag} at offset {r.pos}")
        return _list_body(r, tag & ~LIST, depth + 1, yarp4=yarp4)
    if tag == INT32:
        return r.i32("int32")
    if tag == INT8:
        return int.from_bytes(r.take(1, "int8"), "little", signed=True)
    if tag == INT16:
        return int.from_bytes(r.take(2, "int16"), "little", signed=True)
    if tag == INT64:
        return int(_I64.unpack(r.take(8, "int64"))[0])
    if tag == VOCAB32:
        return Vocab.from_int(r.i32("vocab"))
    if tag == Y4_VOCAB64:
        raw = r.take(8, "vocab64").rstrip(b"\0")
        if not raw or len(raw) > 4 or b"\0" in raw or any(b >= 128 for b in raw):
            raise BottleError("vocab64 is not 1 to 4 ASCII characters")
        return Vocab(raw.decode("ascii"))
    if tag == FLOAT64 and not yarp4 or tag == Y4_FLOAT64 and yarp4:
        return float(_F64.unpack(r.take(8, "float64"))[0])
    if tag == FLOAT32 and not yarp4 or tag == Y4_FLOAT32 and yarp4:
        return float(struct.unpack("<f", r.take(4, "float32"))[0])
    if tag == STRING:
        n = r.length("string length")
        data = r.take(n, "string")
        if data.endswith(b"\0"):
            data = data[:-1]  # YARP 2 sent a terminating NUL
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError:
            raise BottleError(f"bottle string of {n} bytes is not UTF-8") from None
    if tag == BLOB:
        return r.take(r.length("blob length"), "blob")
    raise BottleError(f"unknown bottle tag {tag} at offset {r.pos - 4}")


def _list_body(r: _Reader, same: int, depth: int, *, yarp4: bool) -> list[Item]:
    if depth > MAX_DEPTH:
        raise BottleError(f"bottle nested deeper than {MAX_DEPTH} lists")
    count = r.length("item count", unit=1 if same == INT8 else 2 if same == INT16 else 4)
    if count > MAX_ITEMS:
        raise BottleError(f"bottle has {count} items: at most {MAX_ITEMS} are accepted")
    out: list[Item] = []
    for _ in range(count):
        tag = same if same else r.i32("item tag")
        out.append(_item(r, tag, depth, yarp4=yarp4))
    return out


def _decode_from(r: _Reader, yarp4: bool) -> list[Item]:
    head = r.i32("list tag")
    if not head & LIST or head & ~(LIST | 0xFF):
        raise BottleError(f"not a bottle: first tag is {head}, a bottle starts with a list tag (256 + type)")
    return _list_body(r, head & ~LIST, 1, yarp4=yarp4)


def _decode(data: bytes, yarp4: bool) -> list[Item]:
    r = _Reader(data)
    items = _decode_from(r, yarp4)
    if r.pos != len(data):
        raise BottleError(f"{len(data) - r.pos} bytes after the end of the bottle")
    return items


def decode(data: bytes) -> list[Item]:
    """The items of one binary bottle (YARP 3 tags; YARP 4's float and vocab64 tags when 3's do not fit)."""
    if len(data) > MAX_BOTTLE_BYTES:
        raise BottleError(f"bottle of {len(data)} bytes: at most {MAX_BOTTLE_BYTES} are accepted")
    try:
        return _decode(data, yarp4=False)
    except BottleError as first:
        try:
            return _decode(data, yarp4=True)
        except BottleError:
            raise first from None


def read_bottle(read: Callable[[int], bytes], budget: int = MAX_BOTTLE_BYTES) -> list[Item]:
    """Read exactly one bottle from a stream (``read(n)`` returns n bytes or raises); YARP 3 tags only,
    since a stream cannot be read twice. Lengths beyond ``budget`` bytes are refused before reading."""
    return _decode_from(_Reader(read=read, budget=budget), yarp4=False)


def to_text(items: Sequence[Item]) -> str:
    """The bottle in YARP's text form (``[ok]``, ``"two words"``, ``(1 2)``), for logs and messages."""
    parts = []
    for v in items:
        if isinstance(v, Vocab):
            parts.append(str(v))
        elif isinstance(v, str):
            bare = v and all(c.isalnum() or c in "_-/." for c in v) and not v[0].isdigit() and v[0] not in "-."
            parts.append(v if bare else '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"')
        elif isinstance(v, bytes):
            parts.append("{" + " ".join(str(b) for b in v) + "}")
        elif isinstance(v, list):
            parts.append("(" + to_text(v) + ")")
        elif isinstance(v, float):
            parts.append(repr(v) if math.isfinite(v) else str(v))
        else:
            parts.append(str(v))
    return " ".join(parts)


__all__ = ["BottleError", "Item", "Vocab", "decode", "encode", "read_bottle", "to_text"]
