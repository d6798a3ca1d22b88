"""A strict, minimal CBOR (RFC 8949) reader and deterministic writer for protocol v1.

Why our own and not cbor2: the protocol needs a decoder that *rejects* what cbor2 accepts
(tags, indefinite lengths, nesting beyond the schema, trailing bytes) and never allocates more
than its input, plus a writer that always emits core deterministic encoding with half floats.
cbor2 is used by the tests as an independent reference.
"""

from __future__ import annotations

import math
import struct
from typing import Any

from .errors import ProtocolError

_HALF = struct.Struct(">e")
_SINGLE = struct.Struct(">f")
_DOUBLE = struct.Struct(">d")
_U16 = struct.Struct(">H")
_U32 = struct.Struct(">I")
_U64 = struct.Struct(">Q")

UINT64_MAX = (1 << 64) - 1

#: Containers may nest this deep: the message map (1) and an array or map inside it (2).
MAX_DEPTH = 2


# --------------------------------------------------------------------------- writing

def head(major: int, n: int) -> bytes:
    """The initial byte(s) of an item of ``major`` type with argument ``n``, shortest form."""
    mt = major << 5
    if n < 24:
        return bytes((mt | n,))
    if n < 0x100:
        return bytes((mt | 24, n))
    if n < 0x10000:
        return bytes((mt | 25,)) + _U16.pack(n)
    if n < 0x100000000:
        return bytes((mt | 26,)) + _U32.pack(n)
    return bytes((mt | 27,)) + _U64.pack(n)


# Small unsigned integers are by far the most common item; precompute their encodings.
_SMALL_UINT = [head(0, n) for n in range(256)]


def uint(n: int) -> bytes:
    """Encode an unsigned integer (major type 0) in shortest form."""
    if n < 256:
        return _SMALL_UINT[n]
    return head(0, n)


def half(x: float) -> bytes:
    """Encode a real value as a half-precision float (0xf9 + 2 bytes), rounding to nearest."""
    return b"\xf9" + _HALF.pack(x)


def round_half(x: float) -> float:
    """Round ``x`` to the nearest IEEE 754 binary16 value (what the wire will carry)."""
    return float(_HALF.unpack(_HALF.pack(x))[0])


def tstr(s: str) -> bytes:
    """Encode a text string (major type 3)."""
    b = s.encode("utf-8")
    return head(3, len(b)) + b


def bstr_head(n: int) -> bytes:
    """The head of a byte string of length ``n`` (the bytes follow it)."""
    return head(2, n)


# --------------------------------------------------------------------------- reading

class Reader:
    """A cursor over one CBOR buffer that reads well-formed items under protocol v1's limits."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: bytes | bytearray | memoryview) -> None:
        if isinstance(buf, bytearray):
            buf = memoryview(buf)  # slicing a view, then bytes(), copies a byte string once
        if isinstance(buf, memoryview):
            buf = buf.cast("B") if buf.format != "B" else buf
        elif not isinstance(buf, bytes):
            raise ProtocolError(f"message must be bytes, got {type(buf).__name__}")
        self.buf = buf
        self.pos = 0
        self.end = len(buf)

    def read_item(self, depth: int) -> Any:
        """Read one complete item; ``depth`` is how many containers enclose it."""
        value, self.pos = parse_item(self.buf, self.pos, self.end, depth)
        return value


def _truncated(pos: int, need: int, end: int) -> ProtocolError:
    return ProtocolError(f"truncated message: need {need} byte(s) at offset {pos}, have {max(end - pos, 0)}")


def _argument(buf: Any, pos: int, end: int, ai: int, major: int) -> tuple[int, int]:
    """The argument of an item whose additional info is 24..31; returns (value, new position)."""
    if ai == 24:
        if pos + 1 > end:
            raise _truncated(pos, 1, end)
        return buf[pos], pos + 1
    if ai == 25:
        if pos + 2 > end:
            raise _truncated(pos, 2, end)
        return _U16.unpack_from(buf, pos)[0], pos + 2
    if ai == 26:
        if pos + 4 > end:
            raise _truncated(pos, 4, end)
        return _U32.unpack_from(buf, pos)[0], pos + 4
    if ai == 27:
        if pos + 8 > end:
            raise _truncated(pos, 8, end)
        return _U64.unpack_from(buf, pos)[0], pos + 8
    if ai == 31:
        if major in (2, 3, 4, 5):
            raise ProtocolError(f"indefinite-length item at offset {pos - 1} is not allowed")
        if major == 7:
            raise ProtocolError(f"unexpected 'break' byte 0xff at offset {pos - 1}")
    raise ProtocolError(f"malformed CBOR: reserved additional info {ai} at offset {pos - 1}")


def parse_item(buf: Any, pos: int, end: int, depth: int) -> tuple[Any, int]:
    """Parse one well-formed item at ``pos``; returns (value, position after it).

    ``depth`` counts the containers around the item; more than MAX_DEPTH is rejected, as are
    tags, indefinite lengths and lengths longer than the remaining input (so nothing is
    allocated beyond a small multiple of the input).
    """
    if pos >= end:
        raise ProtocolError(f"truncated message: expected a data item at offset {pos}")
    start = pos
    ib = buf[pos]
    pos += 1
    if ib < 0x18:  # small unsigned integer, the most common item
        return ib, pos
    major, ai = ib >> 5, ib & 0x1F
    if ai < 24:
        n = ai
    elif major == 7 and ai == 25:  # half float
        if pos + 2 > end:
            raise _truncated(pos, 2, end)
        return _HALF.unpack_from(buf, pos)[0], pos + 2
    else:
        n, pos = _argument(buf, pos, end, ai, major)
    if major == 0:
        return n, pos
    if major == 3 or major == 2:
        stop = pos + n
        if stop > end:
            raise _truncated(pos, n, end)
        if major == 2:
            return bytes(buf[pos:stop]), stop
        try:
            return str(buf[pos:stop], "utf-8"), stop
        except UnicodeDecodeError:
            raise ProtocolError(f"text string at offset {start} is not valid UTF-8") from None
    if major == 1:
        return -1 - n, pos
    if major == 4:
        if depth >= MAX_DEPTH:
            raise ProtocolError(f"array at offset {start} nests deeper than the schema allows ({MAX_DEPTH})")
        if n > end - pos:
            raise ProtocolError(f"array at offset {start} claims {n} items, more than the input holds")
        items = []
        d = depth + 1
        for _ in range(n):
            v, pos = parse_item(buf, pos, end, d)
            items.append(v)
        return items, pos
    if major == 5:
        if depth >= MAX_DEPTH:
            raise ProtocolError(f"map at offset {start} nests deeper than the schema allows ({MAX_DEPTH})")
        if 2 * n > end - pos:
            raise ProtocolError(f"map at offset {start} claims {n} pairs, more than the input holds")
        out: dict[Any, Any] = {}
        d = depth + 1
        for _ in range(n):
            k, pos = parse_item(buf, pos, end, d)
            if type(k) is list or type(k) is dict:
                raise ProtocolError(f"map at offset {start} has a container as a key")
            v, pos = parse_item(buf, pos, end, d)
            if k in out:
                raise ProtocolError(f"map at offset {start} has duplicate key {k!r}")
            out[k] = v
        return out, pos
    if major == 6:
        raise ProtocolError(f"CBOR tag {n} at offset {start} is not allowed")
    # major 7: simple values and floats
    if ai == 26:
        return float(_SINGLE.unpack(_U32.pack(n))[0]), pos
    if ai == 27:
        return float(_DOUBLE.unpack(_U64.pack(n))[0]), pos
    if ai == 24 and n < 32:
        raise ProtocolError(f"malformed CBOR: two-byte simple value {n} < 32 at offset {start}")
    return _SIMPLE.get(n, Simple(n)), pos


class Simple:
    """An unassigned CBOR simple value (kept only so unknown keys can be skipped)."""

    __slots__ = ("value",)

    def __init__(self, value: int) -> None:
        self.value = value

    def __repr__(self) -> str:
        return f"simple({self.value})"


_SIMPLE: dict[int, Any] = {20: False, 21: True, 22: None, 23: None}


def is_real(v: Any) -> bool:
    """True for a float item (half, single or double); ints and bools are not reals here."""
    return type(v) is float and not math.isnan(v)
