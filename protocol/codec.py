"""encode() and decode(): protocol v1 messages to and from core-deterministic CBOR.

The key tables below are the schema in data form (they mirror ``ferhal.cddl``): for each kind,
(key, attribute, wire type, required), in ascending key order so the writer emits sorted maps.
"""

from __future__ import annotations

from typing import Any

from . import cbor
from .cbor import Reader, half, parse_bounded, parse_item, skip_item, uint
from .errors import ProtocolError
from .messages import ExpressionMessage, FrameMessage, Kind, Message, StatusMessage

# wire types: u = uint, f = real (float16 on the wire), t = tstr, b = bstr,
#             u8/u4 = array of 8/4 uints, f8 = array of 8 reals,
#             ta = array of tstr, mc = map of tstr to uint
_COMMON = ((1, "seq", "u", True), (2, "stamp", "u", True), (3, "source", "t", True))

FIELDS: dict[Kind, tuple[tuple[int, str, str, bool], ...]] = {
    Kind.EXPRESSION: _COMMON
    + (
        (10, "category", "u", True),
        (11, "confidence", "f", False),
        (12, "votes", "u8", False),
        (13, "scores", "f8", False),
        (14, "valence", "f", False),
        (15, "arousal", "f", False),
        (16, "face", "u4", False),
        (17, "frame", "u", False),
        (18, "raw", "u", False),
        # what a robot shows (ferhal/shown/<robot>, docs/PROTOCOL.md §1): optional, ignored by older decoders
        (19, "commands", "ta", False),
        (24, "colours", "mc", False),
        (25, "shown_at", "u", False),
    ),
    Kind.FRAME: _COMMON
    + (
        (20, "width", "u", True),
        (21, "height", "u", True),
        (22, "encoding", "u", True),
        (23, "data", "b", True),
    ),
    Kind.STATUS: _COMMON + ((30, "state", "u", True), (31, "detail", "t", False)),
}

CLASSES: dict[Kind, type[Any]] = {
    Kind.EXPRESSION: ExpressionMessage,
    Kind.FRAME: FrameMessage,
    Kind.STATUS: StatusMessage,
}

_TYPE_NAMES = {
    "u": "an unsigned integer",
    "f": "a float (half, single or double)",
    "t": "a text string",
    "b": "a byte string",
    "u8": "an array of 8 unsigned integers",
    "u4": "an array of 4 unsigned integers",
    "f8": "an array of 8 floats",
    "ta": "an array of text strings",
    "mc": "a map of text strings to unsigned integers",
}

_KEY_BYTES = [uint(k) for k in range(32)]
_ARRAY8 = cbor.head(4, 8)
_ARRAY4 = cbor.head(4, 4)


# --------------------------------------------------------------------------- encode

def encode(msg: Message) -> bytes:
    """The message as core-deterministic CBOR (sorted uint keys, shortest forms, float16 reals)."""
    try:
        fields = FIELDS[msg.kind]
    except (AttributeError, KeyError):
        raise ProtocolError(f"cannot encode {type(msg).__name__}: not a protocol v1 message") from None
    parts: list[bytes] = []
    n = 1
    parts.append(b"\x00" + uint(msg.kind))
    for key, attr, wt, _req in fields:
        v = getattr(msg, attr)
        if v is None:
            continue
        n += 1
        parts.append(_KEY_BYTES[key])
        if wt == "u":
            parts.append(uint(v))
        elif wt == "f":
            parts.append(half(v))
        elif wt == "t":
            parts.append(cbor.tstr(v))
        elif wt == "b":
            parts.append(cbor.bstr_head(len(v)))
            parts.append(v)
        elif wt == "f8":
            parts.append(_ARRAY8)
            parts.extend(half(x) for x in v)
        elif wt == "ta":
            parts.append(cbor.head(4, len(v)))
            parts.extend(cbor.tstr(x) for x in v)
        elif wt == "mc":  # deterministic order: by the encoded keys' bytes (RFC 8949 §4.2.1)
            parts.append(cbor.head(5, len(v)))
            parts.extend(k + uint(c) for k, c in sorted((cbor.tstr(name), c) for name, c in v))
        else:  # u8 / u4
            parts.append(_ARRAY8 if wt == "u8" else _ARRAY4)
            parts.extend(uint(x) for x in v)
    return cbor.head(5, n) + b"".join(parts)


# --------------------------------------------------------------------------- decode

def _check_wire(key: int, attr: str, wt: str, v: Any) -> Any:
    """Check a decoded value's CBOR type against the schema; ranges are the message class's job."""
    ok: bool
    if wt == "u":
        ok = type(v) is int and v >= 0
    elif wt == "f":
        ok = type(v) is float
    elif wt == "t":
        ok = type(v) is str
    elif wt == "b":
        ok = type(v) is bytes
    elif wt == "ta":
        ok = type(v) is list and all(type(x) is str for x in v)
    elif wt == "mc":
        ok = type(v) is dict and all(type(k) is str and type(c) is int and c >= 0 for k, c in v.items())
    else:
        want = 4 if wt == "u4" else 8
        if type(v) is not list:
            ok = False
        elif len(v) != want:
            raise ProtocolError(f"key {key} ({attr}) has {len(v)} items: must have exactly {want}")
        elif wt == "f8":
            ok = all(type(x) is float for x in v)
        else:
            ok = all(type(x) is int and x >= 0 for x in v)
    if not ok:
        raise ProtocolError(f"key {key} ({attr}) = {_short(v)}: must be {_TYPE_NAMES[wt]}")
    return v


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


_BY_KEY: dict[Kind, dict[int, tuple[str, str]]] = {
    kind: {key: (attr, wt) for key, attr, wt, _ in fields} for kind, fields in FIELDS.items()
}
_REQUIRED: dict[Kind, tuple[tuple[int, str], ...]] = {
    kind: tuple((key, attr) for key, attr, _, req in fields if req) for kind, fields in FIELDS.items()
}
_KINDS = {1: Kind.EXPRESSION, 2: Kind.FRAME, 3: Kind.STATUS}
#: the values of KNOWN_KEYS are built (the kind is known only once key 0 is read); those of every other
#: key are checked and skipped (cbor.skip_item), never built. A field's array holds at most 8 items:
#: a longer one is checked, not built (and then refused)
_MAX_FIELD_ITEMS = 64


def _map_argument(buf: Any, end: int, ai: int) -> tuple[int, int]:
    """The pair count of a top-level map head with additional info ``ai`` >= 24."""
    from .cbor import _argument

    return _argument(buf, 1, end, ai, 5)


_NEEDS_WIRE_CHECK = frozenset({"f", "f8", "u8", "u4", "ta", "mc"})

#: Decode bounds (docs/PROTOCOL.md, identical in the C codec): keys a decoder does not know, per
#: message, and pairs in a map nested inside the message. They keep decode work linear.
MAX_UNKNOWN_KEYS = 32
MAX_NESTED_PAIRS = 32
#: Every key this decoder knows, for some kind.
KNOWN_KEYS = frozenset({0}).union(key for fields in FIELDS.values() for key, _a, _w, _r in fields)


def _check_nested_map(buf: Any, pos: int, end: int) -> None:
    """Refuse a nested map of more than MAX_NESTED_PAIRS pairs at ``pos``, from its head alone.

    A claim longer than the input is left to parse_item (it reports it as truncated, as C does).
    """
    ib = buf[pos]
    if ib >> 5 != 5:
        return
    ai = ib & 0x1F
    if ai < 24:
        n, p = ai, pos + 1
    elif ai <= 27:
        n, p = _map_argument_at(buf, pos + 1, end, ai)
    else:
        return
    if n > MAX_NESTED_PAIRS and 2 * n <= end - p:
        raise ProtocolError(
            f"map at offset {pos} has {n} pairs: a map inside a message may hold at most {MAX_NESTED_PAIRS}"
            " (too many unknown keys)"
        )


def _map_argument_at(buf: Any, pos: int, end: int, ai: int) -> tuple[int, int]:
    """The pair count of a map head whose argument starts at ``pos``."""
    from .cbor import _argument

    return _argument(buf, pos, end, ai, 5)


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Parse one protocol v1 message; anything the spec rejects raises ProtocolError.

    Unknown keys are ignored (their values checked, not built); the image bytes of a frame are
    copied once, out of ``data``.
    """
    if type(data) is bytes:
        buf: Any = data
    else:
        buf = Reader(data).buf
    end = len(buf)
    if end == 0:
        raise ProtocolError("empty message: expected a CBOR map")
    ib = buf[0]
    if ib >> 5 == 6:
        raise ProtocolError("CBOR tag at offset 0 is not allowed: a message is an untagged map")
    if ib >> 5 != 5:
        raise ProtocolError(f"message must be a CBOR map, got major type {ib >> 5} (0x{ib:02x})")
    # Read the top-level map here (saving a call per key) and check each key's type before it
    # goes into the dict: in Python True == 1 == 1.0, so a bool or float key must never reach it.
    ai = ib & 0x1F
    if ai < 24:
        n, pos = ai, 1
    else:
        n, pos = _map_argument(buf, end, ai)
    if 2 * n > end - pos:
        raise ProtocolError(f"map at offset 0 claims {n} pairs, more than the input holds")
    m: dict[Any, Any] = {}
    unknown = 0
    for _ in range(n):
        if pos < end and buf[pos] < 0x18:
            k = buf[pos]
            pos += 1
        else:
            if pos < end and 0xA0 <= buf[pos] < 0xC0:  # a map as a key: refused below, bounded first
                _check_nested_map(buf, pos, end)
            k, pos = parse_item(buf, pos, end, 1)
            if type(k) is not int or k < 0:
                raise ProtocolError(f"map key {_short(k)}: keys must be unsigned integers")
        if k not in KNOWN_KEYS:
            unknown += 1
            if unknown > MAX_UNKNOWN_KEYS:
                raise ProtocolError(
                    f"map at offset 0 has too many unknown keys (key {k} is number {unknown}):"
                    f" a message may hold at most {MAX_UNKNOWN_KEYS}"
                )
        if pos < end and 0xA0 <= buf[pos] < 0xC0:  # a map value: bounded from its head
            _check_nested_map(buf, pos, end)
        if k in KNOWN_KEYS:
            v, pos = parse_bounded(buf, pos, end, 1, _MAX_FIELD_ITEMS)
        else:
            v, pos = None, skip_item(buf, pos, end, 1)  # checked as parse_item would, never built
        if k in m:
            raise ProtocolError(f"map at offset 0 has duplicate key {k!r}")
        m[k] = v
    if pos != end:
        raise ProtocolError(f"{end - pos} trailing byte(s) after the message at offset {pos}")
    k0 = m.get(0)
    kind = _KINDS.get(k0) if type(k0) is int else None  # an array or map value is unhashable
    if kind is None:
        if 0 not in m:
            raise ProtocolError("missing required key 0 (kind)")
        raise ProtocolError(f"key 0 (kind) = {_short(m[0])}: must be 1 (expression), 2 (frame) or 3 (status)")
    for key, attr in _REQUIRED[kind]:
        if key not in m:
            article = "an" if kind is Kind.EXPRESSION else "a"
            raise ProtocolError(f"missing required key {key} ({attr}) in {article} {kind.name.lower()} message")
    spec = _BY_KEY[kind]
    kwargs: dict[str, Any] = {}
    for k, v in m.items():
        f = spec.get(k)
        if f is None:
            continue  # kind itself, or a key this decoder does not know: ignored
        attr, wt = f
        # uint, text and byte fields are type-checked by the message class; reals and arrays
        # are checked here because the class also accepts Python ints and any sequence.
        if wt in _NEEDS_WIRE_CHECK:
            if wt == "f":
                if type(v) is not float:
                    raise ProtocolError(f"key {k} ({attr}) = {_short(v)}: must be {_TYPE_NAMES[wt]}")
            else:
                _check_wire(k, attr, wt, v)
        elif wt == "u" and type(v) is not int:
            raise ProtocolError(f"key {k} ({attr}) = {_short(v)}: must be {_TYPE_NAMES[wt]}")
        kwargs[attr] = v
    return CLASSES[kind](**kwargs)  # type: ignore[no-any-return]
