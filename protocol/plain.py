"""Messages as plain data (dicts of names, numbers and strings), for JSON output and the vectors."""

from __future__ import annotations

from typing import Any

from .categories import Expression
from .messages import Encoding, ExpressionMessage, FrameMessage, Kind, Message, State, StatusMessage

_FIELDS = {
    Kind.EXPRESSION: ("category", "confidence", "votes", "scores", "valence", "arousal", "face", "frame", "raw",
                       "commands", "colours", "shown_at"),
    Kind.FRAME: ("width", "height", "encoding", "data"),
    Kind.STATUS: ("state", "detail"),
}


def to_plain(msg: Message, *, data: str = "hex", names: bool = False) -> dict[str, Any]:
    """The message as a dict in the vectors' form; ``data="size"`` gives a frame's byte count instead of hex.

    With ``names=True``, categories, encodings and states are their lower-case names.
    """
    out: dict[str, Any] = {"kind": msg.kind.name.lower(), "seq": msg.seq, "stamp": msg.stamp, "source": msg.source}
    for name in _FIELDS[msg.kind]:
        v = getattr(msg, name)
        if v is None:
            continue
        if name == "data":
            if data == "size":
                out["data_bytes"] = len(v)
                continue
            v = v.hex()
        elif isinstance(v, Expression | Encoding | State):
            v = v.name.lower() if names else int(v)
        elif name == "colours":
            v = dict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[name] = v
    return out


def _enum(cls: Any, v: Any) -> Any:
    return cls[v.upper()] if isinstance(v, str) else cls(v)


def from_plain(d: dict[str, Any]) -> Message:
    """Build the message a plain dict describes (frame ``data`` as hex; enum fields as codes or names)."""
    d = dict(d)
    kind = d.pop("kind")
    if kind == "expression":
        d["category"] = _enum(Expression, d["category"])
        if d.get("raw") is not None:
            d["raw"] = _enum(Expression, d["raw"])
        return ExpressionMessage(**d)
    if kind == "frame":
        d["data"] = bytes.fromhex(d["data"])
        d["encoding"] = _enum(Encoding, d["encoding"])
        return FrameMessage(**d)
    if kind == "status":
        d["state"] = _enum(State, d["state"])
        return StatusMessage(**d)
    raise ValueError(f"unknown kind {kind!r}: expected expression, frame or status")
