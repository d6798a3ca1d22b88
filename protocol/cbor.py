"""A strict, minimal CBOR (RFC 8949) reader and deterministic writer for protocol v1.

Why our own and not cbor2: the protocol needs a decoder that *rejects* what cbor2 accepts
(tags, indefinite lengths, nesting beyond the schema, trailing bytes) and checks the values of
unknown keys without building them (:func:`skip_item`), plus a writer that always emits core
deterministic encoding with half floats. cbor2 is used by the tests as an independent reference.
"""

from __future__ import annotations

import codecs
import math
import re
import struct
from functools import lru_cache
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


# --------------------------------------------------------------------------- skipping

class Skipped:
    """A well-formed array or map that was checked but not built (too big for any field that reads it)."""

    __slots__ = ("major", "count")

    def __init__(self, major: int, count: int) -> None:
        self.major = major
        self.count = count

    def __len__(self) -> int:
        return self.count

    def __repr__(self) -> str:
        what = "array" if self.major == 4 else "map"
        unit = "items" if self.major == 4 else "pairs"
        return f"<{what} of {self.count} {unit}, not read>"


#: text longer than this is checked for UTF-8 in pieces of this size, never decoded whole
_UTF8_PIECE = 65536
#: the most items one regular-expression pass skips (a power of two)
_RUN = 4096
#: items read one by one after one the regular expression does not cover (long or non-ASCII text)
_DIRECT = 16


def _scalar_item() -> bytes:
    """A regular expression for one scalar item parse_item accepts, of a length its first byte fixes."""
    alts = [
        rb"[\x00-\x17\x20-\x37\x40\x60\xe0-\xf7]",  # one-byte ints, empty strings, simple values
        rb"\xf8[\x20-\xff]",  # two-byte simple values are 32 and up
        rb"[\x18\x38][\x00-\xff]",
        rb"[\x19\x39\xf9][\x00-\xff]{2}",
        rb"[\x1a\x3a\xfa][\x00-\xff]{4}",
        rb"[\x1b\x3b\xfb][\x00-\xff]{8}",
    ]
    for k in range(1, 24):  # short byte strings, and short text strings that are ASCII (so valid UTF-8)
        alts.append(re.escape(bytes((0x40 + k,))) + rb"[\x00-\xff]{%d}" % k)
        alts.append(re.escape(bytes((0x60 + k,))) + rb"[\x00-\x7f]{%d}" % k)
    return rb"(?:" + rb"|".join(alts) + rb")"


_SCALAR = _scalar_item()
#: one short text string, any content (the caller checks the UTF-8 of the whole run at once)
_TEXT = rb"(?:\x60|" + rb"|".join(re.escape(bytes((0x60 + k,))) + rb"[\x00-\xff]{%d}" % k for k in range(1, 24)) + rb")"


@lru_cache(maxsize=32)
def _scalars(n: int, text: bool = False) -> re.Pattern[bytes]:
    """Exactly ``n`` scalar items, or ``n`` short text strings (alternatives cannot overlap: no backtracking)."""
    return re.compile((_TEXT if text else _SCALAR) + rb"{%d}+" % n, re.DOTALL)


def _match_run(buf: Any, pos: int, end: int, size: int) -> int:
    """The end of ``size`` plain scalars or ``size`` valid short texts at ``pos``, or -1.

    Text heads (0x60..0x77) are ASCII, so a run of texts is valid UTF-8 as a whole exactly when
    each text is: the run is checked in one call.
    """
    m = _scalars(size).match(buf, pos, end)
    if m is not None:
        return m.end()
    m = _scalars(size, True).match(buf, pos, end)
    if m is not None:
        try:
            str(buf[pos : m.end()], "utf-8")
        except UnicodeDecodeError:
            return -1  # read one by one, which names the offending text
        return m.end()
    return -1


def _check_utf8(buf: Any, pos: int, stop: int, start: int) -> None:
    """ProtocolError unless buf[pos:stop] is UTF-8; long text is checked piece by piece."""
    try:
        if stop - pos <= _UTF8_PIECE:
            str(buf[pos:stop], "utf-8")
            return
        dec = codecs.getincrementaldecoder("utf-8")()
        view = memoryview(buf)
        for at in range(pos, stop, _UTF8_PIECE):
            dec.decode(view[at : min(at + _UTF8_PIECE, stop)], final=False)
        dec.decode(b"", final=True)
    except UnicodeDecodeError:
        raise ProtocolError(f"text string at offset {start} is not valid UTF-8") from None


def _skip_items(buf: Any, pos: int, end: int, depth: int, n: int) -> int:
    """Skip ``n`` items at ``depth``: runs of scalars in C (a regular expression), the rest one by one."""
    left, run, direct = n, _RUN, 0
    while left:
        if not direct:
            size = min(run, 1 << (left.bit_length() - 1))  # a power of two <= left: few distinct patterns
            stop = _match_run(buf, pos, end, size)
            if stop >= 0:
                pos, left, run = stop, left - size, min(2 * run, _RUN)
                continue
            if size > 1:
                run = size // 2  # something in this run is not a plain scalar: look closer
                continue
            direct = _DIRECT  # the next item is not one: read a few one by one before trying again
        pos = skip_item(buf, pos, end, depth)
        left, direct = left - 1, direct - 1
    return pos


def skip_item(buf: Any, pos: int, end: int, depth: int) -> int:
    """Check one item exactly as :func:`parse_item` would, without building it; the position after it.

    What parse_item rejects, this rejects with the same error; nothing proportional to the item is
    allocated (a nested map's keys are read, so that duplicate keys are still found).
    """
    if pos >= end:
        raise ProtocolError(f"truncated message: expected a data item at offset {pos}")
    start = pos
    ib = buf[pos]
    pos += 1
    if ib < 0x18:
        return pos
    major, ai = ib >> 5, ib & 0x1F
    if ai < 24:
        n = ai
    elif major == 7 and ai == 25:
        if pos + 2 > end:
            raise _truncated(pos, 2, end)
        return pos + 2
    else:
        n, pos = _argument(buf, pos, end, ai, major)
    if major == 0 or major == 1:
        return pos
    if major == 2 or major == 3:
        stop = pos + n
        if stop > end:
            raise _truncated(pos, n, end)
        if major == 3:
            _check_utf8(buf, pos, stop, start)
        return stop
    if major == 4:
        if depth >= MAX_DEPTH:
            raise ProtocolError(f"array at offset {start} nests deeper than the schema allows ({MAX_DEPTH})")
        if n > end - pos:
            raise ProtocolError(f"array at offset {start} claims {n} items, more than the input holds")
        return _skip_items(buf, pos, end, depth + 1, n)
    if major == 5:
        if depth >= MAX_DEPTH:
            raise ProtocolError(f"map at offset {start} nests deeper than the schema allows ({MAX_DEPTH})")
        if 2 * n > end - pos:
            raise ProtocolError(f"map at offset {start} claims {n} pairs, more than the input holds")
        keys: set[Any] = set()
        d = depth + 1
        for _ in range(n):
            k, pos = parse_item(buf, pos, end, d)  # keys are scalars here: built, to compare them
            if type(k) is list or type(k) is dict:
                raise ProtocolError(f"map at offset {start} has a container as a key")
            pos = skip_item(buf, pos, end, d)
            if k in keys:
                raise ProtocolError(f"map at offset {start} has duplicate key {k!r}")
            keys.add(k)
        return pos
    if major == 6:
        raise ProtocolError(f"CBOR tag {n} at offset {start} is not allowed")
    if ai == 24 and n < 32:
        raise ProtocolError(f"malformed CBOR: two-byte simple value {n} < 32 at offset {start}")
    return pos


def parse_bounded(buf: Any, pos: int, end: int, depth: int, max_items: int) -> tuple[Any, int]:
    """parse_item, except that an array or map of more than ``max_items`` is checked, not built
    (it comes back as a :class:`Skipped`)."""
    if pos < end and buf[pos] >> 5 in (4, 5):
        ai = buf[pos] & 0x1F
        if ai >= 24 and ai < 28:
            n, _ = _argument(buf, pos + 1, end, ai, buf[pos] >> 5)
        else:
            n = ai
        if ai < 28 and n > max_items:
            return Skipped(buf[pos] >> 5, n), skip_item(buf, pos, end, depth)
    return parse_item(buf, pos, end, depth)


def is_real(v: Any) -> bool:
    """True for a float item (half, single or double); ints and bools are not reals here."""
    return type(v) is float and not math.isnan(v)
