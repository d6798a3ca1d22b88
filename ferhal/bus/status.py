"""Node status helpers: a status ``seq`` that never goes backwards across processes, and readable text.

A status topic can be written by more than one process over time (a node restarted by its
supervisor, ``ferhal-link`` speaking for a device, two nodes given one name by mistake), so a
per-process counter from 0 would make ``seq`` jump back. :class:`StatusClock` takes ``seq`` from the
wall clock in centiseconds (``max(previous + 1, now)``, modulo 2**32) and moves past any later
``seq`` it sees on the topic, like a Lamport clock (docs/PROTOCOL.md §4, "Status seq").
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from ferhal.protocol import State

SEQ_MODULO = 2**32
#: clock ticks per second: 2**32 centiseconds is 497 days, so serial-number comparison (RFC 1982)
#: of two statuses stays right for statuses up to 248 days apart
TICKS_PER_SECOND = 100
#: status detail limit (docs/PROTOCOL.md §1, key 31)
DETAIL_BYTES = 256


def seq_after(a: int, b: int) -> bool:
    """Whether ``a`` comes after ``b`` in serial-number arithmetic modulo 2**32 (RFC 1982)."""
    return 0 < (a - b) % SEQ_MODULO < SEQ_MODULO // 2


class StatusClock:
    """Hands out status ``seq`` values: strictly increasing, at least the clock, past anything observed."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._last: int | None = None  # unwrapped

    def _now(self) -> int:
        return int(self._clock() * TICKS_PER_SECOND)

    def next(self) -> int:
        """The next ``seq`` to send (mod 2**32)."""
        with self._lock:
            now = self._now()
            self._last = now if self._last is None else max(self._last + 1, now)
            return self._last % SEQ_MODULO

    def observe(self, seq: int) -> None:
        """Another publisher on our topic used ``seq``: continue after it if it is ahead of us."""
        if not isinstance(seq, int) or not 0 <= seq < SEQ_MODULO:
            return
        with self._lock:
            last = self._now() - 1 if self._last is None else self._last
            ahead = (seq - last) % SEQ_MODULO
            if 0 < ahead < SEQ_MODULO // 2:
                self._last = last + ahead


def clip(text: str, limit: int = DETAIL_BYTES) -> str:
    """``text`` cut to ``limit`` UTF-8 bytes, ending in "…" when it was cut (never mid-character)."""
    data = text.encode("utf-8")
    if len(data) <= limit:
        return text
    return data[: limit - 3].decode("utf-8", "ignore") + "…"


def describe(state: int, detail: str) -> str:
    """A status as one readable line: ``fault: serial port /dev/ttyUSB0 lost; retrying every 2 s``."""
    try:
        name = State(state).name.lower()
    except ValueError:
        name = f"state {state}"
    return f"{name}: {detail}" if detail else name


__all__ = ["DETAIL_BYTES", "SEQ_MODULO", "StatusClock", "clip", "describe", "seq_after"]
