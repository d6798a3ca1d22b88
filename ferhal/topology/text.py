"""Text the runner shows a person: non-printable characters escaped, command lines quoted for pasting.

A topology file may come from someone else; an escape sequence or a carriage return in it must not
be able to rewrite what a reviewer sees in a plan or a log line.
"""

from __future__ import annotations

import logging
import shlex
from collections.abc import Iterable

_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}


def _escape_char(ch: str, byte_limit: int = 0x100) -> str:
    if ch in _NAMED:
        return _NAMED[ch]
    code = ord(ch)
    if code < byte_limit:
        return f"\\x{code:02x}"
    if code < 0x10000:
        return f"\\u{code:04x}"
    return f"\\U{code:08x}"


def escape(text: str) -> str:
    """``text`` with every non-printable character (C0, C1, DEL, format and separator marks) as ``\\xHH``,
    ``\\uHHHH`` or ``\\n``/``\\r``/``\\t``; printable text, spaces included, is unchanged."""
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() else _escape_char(ch) for ch in text)


def shell_quote(arg: str) -> str:
    """One argument as a POSIX shell word; with non-printable characters, bash's ``$'...'`` with escapes.

    In ``$'...'`` ``\\xHH`` is a byte, so characters from U+0080 up are written ``\\uHHHH`` (UTF-8).
    """
    if arg.isprintable():
        return shlex.quote(arg)
    special = {"\\": "\\\\", "'": "\\'"}
    body = "".join(special.get(ch) or (ch if ch.isprintable() else _escape_char(ch, 0x80)) for ch in arg)
    return f"$'{body}'"


def shell_join(args: Iterable[str]) -> str:
    """A command line a user can paste into bash to run the same argv (see :func:`shell_quote`)."""
    return " ".join(shell_quote(a) for a in args)


class EscapingFormatter(logging.Formatter):
    """A log formatter whose every line has its non-printable characters escaped (tracebacks included)."""

    def format(self, record: logging.LogRecord) -> str:
        return escape(super().format(record))


__all__ = ["EscapingFormatter", "escape", "shell_join", "shell_quote"]
