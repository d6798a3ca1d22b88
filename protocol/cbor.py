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
        if isinstance(buf, memoryview):
            buf = buf.cast("B") if buf.format != "B" else buf
        elif not isinstance(buf, bytes | bytearray):
            raise ProtocolError(f"message must be bytes, got {type(buf).__name__}")
        self.buf = buf
        self.pos = 0
        self.end = len(buf)

    def _need(self, n: int) -> None:
        if self.pos + n > self.end:
            raise ProtocolError(
                f"truncated message: need {n} more byte(s) at offset {self.pos}, have {self.end - self.pos}"
            )

    def read_head(self) -> tuple[int, int, int]:
        """Read an initial byte and its argument; returns (major, additional info, argument)."""
        if self.pos >= self.end:
            raise ProtocolError(f"truncated message: expected a data item at offset {self.pos}")
        ib = self.buf[self.pos]
        self.pos += 1
        major, ai = ib >> 5, ib & 0x1F
        if ai < 24:
            return major, ai, ai
        if ai == 24:
            self._need(1)
            v = self.buf[self.pos]
            self.pos += 1
            return major, ai, v
        if ai == 25:
            self._need(2)
            v = _U16.unpack_from(self.buf, self.pos)[0]
            self.pos += 2
            return major, ai, v
        if ai == 26:
            self._need(4)
            v = _U32.unpack_from(self.buf, self.pos)[0]
            self.pos += 4
            return major, ai, v
        if ai == 27:
            self._need(8)
            v = _U64.unpack_from(self.buf, self.pos)[0]
            self.pos += 8
            return major, ai, v
        if ai == 31:
            if major in (2, 3, 4, 5):
                raise ProtocolError(f"indefinite-length item at offset {self.pos - 1} is not allowed")
            if major == 7:
                raise ProtocolError(f"unexpected 'break' byte 0xff at offset {self.pos - 1}")
        raise ProtocolError(f"malformed CBOR: reserved additional info {ai} at offset {self.pos - 1}")

    def read_item(self, depth: int) -> Any:
        """Read one complete item; ``depth`` is how many containers enclose it."""
        start = self.pos
        major, ai, n = self.read_head()
        if major == 0:
            return n
        if major == 1:
            return -1 - n
        if major == 2:
            self._need(n)
            b = bytes(self.buf[self.pos : self.pos + n])
            self.pos += n
            return b
        if major == 3:
            self._need(n)
            raw = self.buf[self.pos : self.pos + n]
            self.pos += n
            try:
                return bytes(raw).decode("utf-8")
            except UnicodeDecodeError:
                raise ProtocolError(f"text string at offset {start} is not valid UTF-8") from None
        if major == 4:
            if depth + 1 > MAX_DEPTH:
                raise ProtocolError(f"array at offset {start} nests deeper than the schema allows ({MAX_DEPTH})")
            if n > self.end - self.pos:
                raise ProtocolError(f"array at offset {start} claims {n} items, more than the input holds")
            return [self.read_item(depth + 1) for _ in range(n)]
        if major == 5:
            if depth + 1 > MAX_DEPTH:
                raise ProtocolError(f"map at offset {start} nests deeper than the schema allows ({MAX_DEPTH})")
            if 2 * n > self.end - self.pos:
                raise ProtocolError(f"map at offset {start} claims {n} pairs, more than the input holds")
            out: dict[Any, Any] = {}
            for _ in range(n):
                k = self.read_item(depth + 1)
                if isinstance(k, list | dict):
                    raise ProtocolError(f"map at offset {start} has a container as a key")
                v = self.read_item(depth + 1)
                if k in out:
                    raise ProtocolError(f"map at offset {start} has duplicate key {k!r}")
                out[k] = v
            return out
        if major == 6:
            raise ProtocolError(f"CBOR tag {n} at offset {start} is not allowed")
        # major 7: simple values and floats
        if ai == 25:
            return float(_HALF.unpack(_U16.pack(n))[0])
        if ai == 26:
            return float(_SINGLE.unpack(_U32.pack(n))[0])
        if ai == 27:
            return float(_DOUBLE.unpack(_U64.pack(n))[0])
        if ai == 24 and n < 32:
            raise ProtocolError(f"malformed CBOR: two-byte simple value {n} < 32 at offset {start}")
        return _SIMPLE.get(n, Simple(n))


class Simple(int):
    """An unassigned CBOR simple value (kept only so unknown keys can be skipped)."""


_SIMPLE: dict[int, Any] = {20: False, 21: True, 22: None, 23: None}


def is_real(v: Any) -> bool:
    """True for a float item (half, single or double); ints and bools are not reals here."""
    return type(v) is float and not math.isnan(v)
