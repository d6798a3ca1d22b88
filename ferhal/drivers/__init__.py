"""The small driver base: what every robot driver offers, and how drivers are found by name.

Drivers live in their own packages and register a plugin class in the entry-point group
``ferhal.drivers``; nothing here imports a driver by name, so another package can add a robot.
"""

from __future__ import annotations

import argparse
import threading
from abc import ABC, abstractmethod
from importlib.metadata import entry_points
from types import TracebackType
from typing import Any, ClassVar

from ferhal.errors import DriverError
from ferhal.protocol.categories import Expression

ENTRY_POINT_GROUP = "ferhal.drivers"


class Driver(ABC):
    """A robot face: ``show(expression)`` makes the robot show it; ``close()`` lets go of the device."""

    @abstractmethod
    def show(self, expression: Expression | str | int) -> None:
        """Make the robot show ``expression`` (an Expression, its name or its code)."""

    @abstractmethod
    def close(self) -> None:
        """Release the device; idempotent."""

    @property
    def status(self) -> tuple[int, str]:
        """(state, detail) as protocol v1 status: 0 offline, 1 online, 2 fault."""
        return (1, "")

    def __enter__(self) -> Driver:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class DriverPlugin(ABC):
    """What a driver registers under ``ferhal.drivers``: how to open it from Python and from the CLI."""

    #: the name in the entry-point group, e.g. ``"icub"``
    name: ClassVar[str]
    #: the topic ``ferhal-drive`` subscribes to by default
    default_topic: ClassVar[str]
    #: a one-line description for ``ferhal-drive --help``
    summary: ClassVar[str] = ""

    @classmethod
    @abstractmethod
    def open(cls, **kwargs: Any) -> Driver:
        """Open the driver with keyword options (those of ``ferhal.open_driver``)."""

    @classmethod
    @abstractmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """Add this driver's own command-line options to ``ferhal-drive NAME``."""

    @classmethod
    @abstractmethod
    def open_from_args(cls, args: argparse.Namespace) -> Driver:
        """Open the driver from parsed ``ferhal-drive`` options."""


_lock = threading.Lock()


def available_drivers() -> dict[str, Any]:
    """The registered driver entry points by name."""
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def load_plugin(name: str) -> type[DriverPlugin]:
    """Load the plugin class registered as ``name``; a clear DriverError when there is none."""
    with _lock:
        eps = available_drivers()
    if name not in eps:
        known = ", ".join(sorted(eps)) or "none"
        raise DriverError(f"unknown driver {name!r}: registered drivers are {known}")
    try:
        plugin = eps[name].load()
    except (ImportError, AttributeError) as exc:  # a missing module, or a missing class in it
        raise DriverError(f"driver {name!r} ({eps[name].value}) cannot be loaded: {exc}") from exc
    return plugin  # type: ignore[no-any-return]


def open_driver(name: str, **kwargs: Any) -> Driver:
    """Open the driver registered as ``name`` with its keyword options."""
    return load_plugin(name).open(**kwargs)


__all__ = ["Driver", "DriverPlugin", "ENTRY_POINT_GROUP", "available_drivers", "load_plugin", "open_driver"]
