"""A progress bar on stderr that redraws in place on a terminal and stays silent when stderr is a file or pipe."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """``step()`` once per item; on a tty the bar is redrawn at most every ``interval`` seconds and ended with
    a newline by ``close()``; elsewhere (logs, pipes) nothing is written."""

    def __init__(
        self,
        total: int,
        label: str = "",
        stream: TextIO | None = None,
        interval: float = 0.1,
        quiet: bool = False,
    ) -> None:
        self.total = max(0, total)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.interval = interval
        self.done = 0
        self.enabled = not quiet and bool(getattr(self.stream, "isatty", lambda: False)())
        self._last = float("-inf")

    def line(self) -> str:
        """The bar as text, e.g. ``eval  12/40 [#######.................]  30%``."""
        frac = self.done / self.total if self.total else 1.0
        width = 24
        filled = int(frac * width)
        n = len(str(self.total))
        return f"{self.label} {self.done:>{n}}/{self.total} [{'#' * filled}{'.' * (width - filled)}] {frac:4.0%}"

    def step(self, n: int = 1) -> None:
        """Count ``n`` more items done."""
        self.done += n
        now = time.monotonic()
        if self.enabled and (now - self._last >= self.interval or self.done >= self.total):
            self._last = now
            self.stream.write("\r" + self.line())
            self.stream.flush()

    def close(self) -> None:
        """End the bar's line (tty only)."""
        if self.enabled:
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()
            self.enabled = False
