"""Where received messages wait for a consumer thread: a bounded FIFO and a keep-latest slot.

Both are fed from the client's network thread and never block it: the FIFO drops its oldest
entry when full, the slot keeps only the newest. Both count what they drop.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from types import TracebackType
from typing import Any, Generic, TypeVar

T = TypeVar("T")
Item = tuple[str, Any]

#: longest single wait, so a consumer re-checks for close() even if a wake-up were lost
_WAIT_SLICE = 1.0


class _Sink(Generic[T]):
    """Shared machinery: a condition, a closed flag and the callback that ends the subscription."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._closed = False
        self._on_close: Callable[[], None] | None = None
        self.dropped = 0
        self.received = 0

    @property
    def closed(self) -> bool:
        """Whether close() was called (or the bus closed)."""
        return self._closed

    def close(self) -> None:
        """Stop receiving: unsubscribe and wake every waiting consumer; idempotent."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            on_close, self._on_close = self._on_close, None
            self._cond.notify_all()
        if on_close is not None:
            on_close()

    def _wait(self, ready: Callable[[], bool], timeout: float | None) -> bool:
        """Wait (holding the condition) until ``ready()`` or closed or timeout; True if ready."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not ready():
            if self._closed:
                return False
            if deadline is None:
                step = _WAIT_SLICE
            else:
                step = deadline - time.monotonic()
                if step <= 0:
                    return False
                step = min(step, _WAIT_SLICE)
            self._cond.wait(step)
        return True

    def __enter__(self: Any) -> Any:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class MessageStream(_Sink[Item]):
    """A bounded FIFO of (topic, message); iterate it, or ``get(timeout)``; full means oldest dropped."""

    def __init__(self, maxsize: int = 1000, timeout: float | None = None) -> None:
        super().__init__()
        if maxsize < 1:
            raise ValueError(f"maxsize {maxsize} must be at least 1")
        self._items: deque[Item] = deque()
        self._maxsize = maxsize
        self._timeout = timeout

    def put(self, item: Item) -> None:
        """Add one item without blocking (called on the network thread)."""
        with self._cond:
            if self._closed:
                return
            self.received += 1
            if len(self._items) >= self._maxsize:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify()

    def get(self, timeout: float | None = None) -> Item | None:
        """The oldest waiting item, or None after ``timeout`` seconds or once closed and drained."""
        with self._cond:
            if not self._wait(lambda: bool(self._items), timeout) and not self._items:
                return None
            return self._items.popleft()

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def __iter__(self) -> Iterator[Item]:
        return self

    def __next__(self) -> Item:
        """The next item; StopIteration when none came within the stream's timeout, or when closed."""
        item = self.get(self._timeout)
        if item is None:
            raise StopIteration
        return item


class Latest(_Sink[Item]):
    """Keep-latest: ``get(timeout)`` returns the newest untaken (topic, message); older ones are dropped."""

    def __init__(self) -> None:
        super().__init__()
        self._item: Item | None = None

    def put(self, item: Item) -> None:
        """Replace the waiting item with this newer one (called on the network thread)."""
        with self._cond:
            if self._closed:
                return
            self.received += 1
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self._cond.notify_all()

    def get(self, timeout: float | None = None) -> Item | None:
        """The newest untaken item, waiting up to ``timeout`` seconds for one; None if none came."""
        with self._cond:
            if not self._wait(lambda: self._item is not None, timeout) and self._item is None:
                return None
            item, self._item = self._item, None
            return item

    def __iter__(self) -> Iterator[Item]:
        """Yield newest items until closed."""
        while True:
            item = self.get(_WAIT_SLICE)
            if item is not None:
                yield item
            elif self._closed:
                return
