"""Temporal smoothing of per-frame categories: the reference robot filter (docs/HARDWARE.md §1)."""

from __future__ import annotations

from collections import Counter, deque

from ferhal.errors import ConfigError
from ferhal.protocol.categories import Expression


class ModeFilter:
    """The mode of the last ``n`` categories, used only if it occurs at least ``min_count`` times,
    else ``fallback``. Ties between equally frequent categories go to the lower index."""

    def __init__(self, n: int = 6, min_count: int = 3, fallback: Expression = Expression.NEUTRAL) -> None:
        if n < 1:
            raise ConfigError(f"smoothing window n={n}: must be >= 1")
        if not 1 <= min_count <= n:
            raise ConfigError(f"smoothing min_count={min_count}: must be 1..n ({n})")
        self.n = n
        self.min_count = min_count
        self.fallback = Expression.parse(fallback)
        self._window: deque[Expression] = deque(maxlen=n)

    def update(self, category: Expression | int | str) -> Expression:
        """Add one per-frame category and return the smoothed one."""
        self._window.append(Expression.parse(category))
        return self.value

    @property
    def value(self) -> Expression:
        """The smoothed category for the current window."""
        if not self._window:
            return self.fallback
        counts = Counter(self._window)
        best = max(counts.values())
        mode = min(c for c, k in counts.items() if k == best)
        return mode if best >= self.min_count else self.fallback

    def reset(self) -> None:
        """Forget the window (e.g. when the tracked face is lost)."""
        self._window.clear()

    def __len__(self) -> int:
        return len(self._window)
