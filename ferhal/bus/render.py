"""Protocol messages as one line of text or as JSON-ready dicts (bytes shown as their size, never dumped).

Text from the bus (topics, details, undecodable payloads) is escaped before it reaches a terminal:
a hostile broker can send control characters (C0, DEL and C1 such as U+009B, a CSI) that mosquitto refuses.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import enum
import json
from typing import Any

_HEADER = ("kind", "source", "seq", "stamp")
_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t", "\\": "\\\\"}
#: what ``--raw`` shows of one payload at most
RAW_SHOWN = 1024
#: expression fields in the order a reader wants them: the smoothed category next to the raw one
_EXPRESSION_ORDER = ("category", "raw", "confidence", "scores", "votes", "valence", "arousal", "face", "frame")


def _escape_char(c: str) -> str:
    n = ord(c)
    if n < 0x100:
        return f"\\x{n:02x}"
    if n < 0x10000:
        return f"\\u{n:04x}"
    return f"\\U{n:08x}"


def escape(text: str, quote: str = "") -> str:
    """``text`` safe for a terminal: non-printable characters (controls, C1, format, separators) as escapes."""
    if text.isprintable() and "\\" not in text and (not quote or quote not in text):
        return text
    out = []
    for c in text:
        if c in _NAMED:
            out.append(_NAMED[c])
        elif c == quote:
            out.append("\\" + c)
        elif not c.isprintable():
            out.append(_escape_char(c))
        else:
            out.append(c)
    return "".join(out)


def json_line(obj: Any) -> str:
    """``json.dumps`` that keeps readable Unicode but escapes what a terminal would act on (C1, DEL, format)."""
    text = json.dumps(obj, ensure_ascii=False)
    if text.isprintable():
        return text
    out = []
    for c in text:
        if c.isprintable():
            out.append(c)
        elif ord(c) < 0x10000:
            out.append(f"\\u{ord(c):04x}")
        else:  # JSON spells characters beyond the BMP as a surrogate pair
            n = ord(c) - 0x10000
            out.append(f"\\u{0xD800 + (n >> 10):04x}\\u{0xDC00 + (n & 0x3FF):04x}")
    return "".join(out)


def _kind_name(message: Any) -> str:
    kind = getattr(message, "kind", None)
    if isinstance(kind, enum.Enum):
        return kind.name.lower()
    name = type(message).__name__
    return name.removesuffix("Message").lower() or str(kind)


def _value(value: Any) -> Any:
    """A JSON-ready value: enums by name, bytes by size, tuples as lists."""
    if isinstance(value, enum.Enum):
        return value.name.lower()
    if isinstance(value, bytes | bytearray | memoryview):
        return {"bytes": len(value)}
    if isinstance(value, tuple | list):
        return [_value(v) for v in value]
    return value


def _fields(message: Any) -> list[tuple[str, Any]]:
    """(name, value) of the set fields, in declaration order, without the common header."""
    if dataclasses.is_dataclass(message):
        items = [(f.name, getattr(message, f.name)) for f in dataclasses.fields(message)]
    else:
        items = list(vars(message).items())
    return [(k, v) for k, v in items if v is not None and k not in _HEADER]


def stamp_text(stamp: Any) -> str:
    """Microseconds since the epoch as UTC ISO 8601, ``2023-11-14T22:13:20.000000Z``."""
    try:
        t = _dt.datetime.fromtimestamp(int(stamp) / 1e6, tz=_dt.UTC)
    except (TypeError, ValueError, OverflowError, OSError):
        return escape(str(stamp))
    return t.strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def to_dict(topic: str, message: Any, retained: bool = False) -> dict[str, Any]:
    """A JSON-ready dict: topic, retained, kind, common keys, then the set fields; ``data`` becomes ``data_size``."""
    out: dict[str, Any] = {"topic": topic, "retained": retained, "kind": _kind_name(message)}
    for key in ("source", "seq", "stamp"):
        out[key] = _value(getattr(message, key, None))
    for name, value in _fields(message):
        if isinstance(value, bytes | bytearray | memoryview):
            out[f"{name}_size"] = len(value)
        else:
            out[name] = _value(value)
    return out


def _field_text(value: Any, expression: bool) -> str:
    if isinstance(value, bytes | bytearray | memoryview):
        return f"<{len(value)} bytes>"
    if isinstance(value, str):
        return f'"{escape(value, quote=chr(34))}"'
    if isinstance(value, float):
        return f"{value:.2f}" if expression else f"{value:g}"
    if isinstance(value, tuple | list) and expression and any(isinstance(v, float) for v in value):
        return "[" + ",".join(f"{v:.2f}" for v in value) + "]"
    v = _value(value)
    return json.dumps(v, separators=(",", ":")) if isinstance(v, list | dict) else escape(str(v))


def to_line(topic: str, message: Any, retained: bool = False) -> str:
    """Compact human form: ``topic kind source #seq stamp name=value ... [retained]``.

    Expressions put the raw (per-frame) category beside the smoothed one and round reals to 2 places.
    """
    head = (
        f"{escape(topic)} {_kind_name(message)} {escape(str(getattr(message, 'source', '?')))} "
        f"#{getattr(message, 'seq', '?')} {stamp_text(getattr(message, 'stamp', None))}"
    )
    fields = _fields(message)
    expression = _kind_name(message) == "expression"
    if expression:
        rank = {name: i for i, name in enumerate(_EXPRESSION_ORDER)}
        fields.sort(key=lambda item: rank.get(item[0], len(rank)))
    parts = [head] + [f"{name}={_field_text(value, expression)}" for name, value in fields]
    if retained:
        parts.append("[retained]")
    return " ".join(parts)


def error_dict(topic: str, payload: bytes, reason: str, retained: bool = False) -> dict[str, Any]:
    """The JSON form of a payload that did not decode."""
    return {"topic": topic, "retained": retained, "error": reason, "size": len(payload)}


def error_line(topic: str, payload: bytes, reason: str, retained: bool = False) -> str:
    """The human form of a payload that did not decode: topic, size, the decoder's reason."""
    mark = " [retained]" if retained else ""
    return f"{escape(topic)} undecodable ({len(payload)} bytes): {escape(reason)}{mark}"


def raw_dict(topic: str, payload: bytes, retained: bool = False) -> dict[str, Any]:
    """A payload that is not protocol v1 (``--raw``): its text when it is UTF-8, else its hex; both capped."""
    out: dict[str, Any] = {"topic": topic, "retained": retained, "size": len(payload)}
    chunk = payload[: RAW_SHOWN * 4]
    try:
        out["text"] = chunk.decode("utf-8")[:RAW_SHOWN]
    except UnicodeDecodeError as exc:
        if len(chunk) < len(payload) and exc.reason == "unexpected end of data":  # cut inside a character
            out["text"] = chunk[: exc.start].decode("utf-8")[:RAW_SHOWN]
        else:
            out["hex"] = payload[:RAW_SHOWN].hex()
    return out


def raw_line(topic: str, payload: bytes, retained: bool = False) -> str:
    """``topic "text"`` (escaped) for UTF-8 payloads, ``topic <N bytes> hex`` for the rest; capped."""
    d = raw_dict(topic, payload, retained)
    if "text" in d:
        body = f'"{escape(d["text"], quote=chr(34))}"'
        shown = len(d["text"].encode("utf-8"))
    else:
        body = f"<{len(payload)} bytes> {d['hex']}"
        shown = len(d["hex"]) // 2
    more = f" ...({len(payload) - shown} more bytes)" if shown < len(payload) else ""
    return f"{escape(topic)} {body}{more}{' [retained]' if retained else ''}"
