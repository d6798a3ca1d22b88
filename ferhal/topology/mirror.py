"""Mirrored methods: one application runs as several instances, each in its own role.

A method marked :func:`mirrored` is *computed* on the instance whose role is the method's
publisher, which publishes the result on the bus; on every other instance, calling the same
method *receives* that result instead of computing it. This is how the reference system's
mirrored manager works, without a middleware wrapper::

    class Manager:
        def __init__(self, bus, role):
            self.mirror = Mirror(bus, role=role, namespace="ferhal/mirror/lab")

        @mirrored(publisher="pc-a")
        def decide(self, msg):          # runs on pc-a only
            return msg.replace(source="manager")

    # on pc-a:    Manager(bus, "pc-a").decide(msg)      computes, publishes, returns the result
    # on pc-icub: Manager(bus, "pc-icub").decide()      returns the next result pc-a published

Results are protocol v1 messages (or None: nothing is published). Receivers keep a bounded queue
per method, so a slow instance loses the oldest results, never the newest.
"""

from __future__ import annotations

import functools
import logging
import threading
from collections.abc import Callable
from typing import Any, TypeVar

from ferhal.errors import ConfigError

log = logging.getLogger(__name__)

F = TypeVar("F", bound=Callable[..., Any])


class Mirror:
    """The bus, the role of this instance, and where mirrored results travel."""

    def __init__(
        self,
        bus: Any,
        role: str,
        namespace: str = "ferhal/mirror",
        publishers: dict[str, str] | None = None,
        queue_size: int = 100,
    ) -> None:
        if not role:
            raise ConfigError("a mirrored instance needs a role (the node name)")
        self.bus = bus
        self.role = role
        self.namespace = namespace.rstrip("/")
        self.publishers = dict(publishers or {})
        self.queue_size = queue_size
        self._streams: dict[str, Any] = {}
        self._lock = threading.Lock()

    def topic(self, method: str) -> str:
        """The topic a method's results travel on."""
        return f"{self.namespace}/{method}"

    def publisher_of(self, method: str, default: str | None) -> str:
        """The role that computes ``method``: the Mirror's override, else the decorator's, else this role."""
        return self.publishers.get(method) or default or self.role

    def computes(self, method: str, default: str | None) -> bool:
        """True when this instance computes ``method`` rather than receiving it."""
        return self.publisher_of(method, default) == self.role

    def listen(self, method: str) -> None:
        """Start receiving ``method``'s results now (so none published from here on is missed)."""
        with self._lock:
            if method not in self._streams:
                self._streams[method] = self.bus.messages(self.topic(method), maxsize=self.queue_size)

    def receive(self, method: str, timeout: float | None) -> Any:
        """The next result of ``method`` published by its publisher, or None after ``timeout`` seconds."""
        self.listen(method)
        stream = self._streams[method]
        item = stream.get(timeout=timeout)
        return None if item is None else item[1]

    def publish(self, method: str, result: Any, retain: bool = False) -> None:
        """Send a computed result to the other instances (``retain``: also to one that joins later)."""
        if result is not None:
            self.bus.publish(self.topic(method), result, qos=1, retain=retain)

    def close(self) -> None:
        """Stop receiving."""
        with self._lock:
            for s in self._streams.values():
                s.close()
            self._streams.clear()


def mirrored(publisher: str | None = None, *, timeout: float | None = 1.0, retain: bool = False) -> Callable[[F], F]:
    """Mark a method as mirrored: computed where the role is ``publisher``, received elsewhere.

    The instance must have a ``mirror`` attribute (a :class:`Mirror`). On a receiving instance
    the call's arguments are ignored and it returns the next published result, or None after
    ``timeout`` seconds (``timeout=`` may also be passed to the call). ``retain``: the last result
    is kept by the broker, so an instance that starts (or restarts) later receives it at once.
    """

    def wrap(fn: F) -> F:
        name = fn.__name__

        @functools.wraps(fn)
        def call(self: Any, *args: Any, timeout: float | None = timeout, **kwargs: Any) -> Any:
            mirror: Mirror = self.mirror
            if mirror.computes(name, publisher):
                result = fn(self, *args, **kwargs)
                mirror.publish(name, result, retain)
                return result
            return mirror.receive(name, timeout)

        call.__mirrored__ = (name, publisher)  # type: ignore[attr-defined]
        return call  # type: ignore[return-value]

    return wrap
