"""Protocol messages as one line of text or as JSON-ready dicts (bytes shown as their size, never dumped)."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import enum
import json
from typing import Any

_HEADER = ("kind", "source", "seq", "stamp")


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
    """Microseconds since the epoch as UTC ``HH:MM:SS.ffffff`` (the date is left out: it is a live view)."""
    try:
        t = _dt.datetime.fromtimestamp(int(stamp) / 1e6, tz=_dt.UTC)
    except (TypeError, ValueError, OverflowError, OSError):
        return str(stamp)
    return t.strftime("%H:%M:%S.%f")


def to_dict(topic: str, message: Any) -> dict[str, Any]:
    """A JSON-ready dict: topic, kind, common keys, then the set fields; ``data`` becomes ``data_size``."""
    out: dict[str, Any] = {"topic": topic, "kind": _kind_name(message)}
    for key in ("source", "seq", "stamp"):
        out[key] = _value(getattr(message, key, None))
    for name, value in _fields(message):
        if isinstance(value, bytes | bytearray | memoryview):
            out[f"{name}_size"] = len(value)
        else:
            out[name] = _value(value)
    return out


def to_line(topic: str, message: Any) -> str:
    """Compact human form: ``topic kind source #seq HH:MM:SS.ffffff name=value ...``."""
    head = (
        f"{topic} {_kind_name(message)} {getattr(message, 'source', '?')} "
        f"#{getattr(message, 'seq', '?')} {stamp_text(getattr(message, 'stamp', None))}"
    )
    parts = [head]
    for name, value in _fields(message):
        if isinstance(value, bytes | bytearray | memoryview):
            parts.append(f"{name}=<{len(value)} bytes>")
        elif isinstance(value, str):
            parts.append(f"{name}={json.dumps(value, ensure_ascii=False)}")
        elif isinstance(value, float):
            parts.append(f"{name}={value:g}")
        else:
            v = _value(value)
            text = json.dumps(v, separators=(",", ":")) if isinstance(v, list | dict) else str(v)
            parts.append(f"{name}={text}")
    return " ".join(parts)


def error_dict(topic: str, payload: bytes, reason: str) -> dict[str, Any]:
    """The JSON form of a payload that did not decode."""
    return {"topic": topic, "error": reason, "size": len(payload)}


def error_line(topic: str, payload: bytes, reason: str) -> str:
    """The human form of a payload that did not decode: topic, size, the decoder's reason."""
    return f"{topic} undecodable ({len(payload)} bytes): {reason}"
