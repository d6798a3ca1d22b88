"""The root of ferhal's exception family, defined at the bottom layer so the protocol stays import-free."""

from __future__ import annotations


class FerhalError(Exception):
    """Base class of every error ferhal raises on purpose."""


class ProtocolError(FerhalError, ValueError):
    """A message or frame breaks docs/PROTOCOL.md; the text names the key, the value and the rule."""


class FramingError(ProtocolError):
    """A byte-stream frame is bad: COBS, CRC or size; ``reason`` is a short tag for counters."""

    def __init__(self, message: str, *, reason: str = "framing") -> None:
        super().__init__(message)
        self.reason = reason
