"""The small driver base: what every robot driver offers, and how drivers are found by name.

Drivers live in their own packages and register a plugin class in the entry-point group
``ferhal.drivers``; nothing here imports a driver by name, so another package can add a robot.
"""

from __future__ import annotations

import argparse
import threading
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping
from importlib.metadata import entry_points
from types import TracebackType
from typing import Any, ClassVar

from ferhal.errors import ConfigError, DriverError
from ferhal.protocol.categories import Expression

from .options import RESERVED, SERIAL_SCHEMES, Option, check_serial_port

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
    #: the driver's own options, as data: ``ferhal-drive NAME`` builds its flags from them and
    #: ``ferhal run`` checks a topology's ``options`` table against them before anything starts
    options: ClassVar[tuple[Option, ...]] = ()

    @classmethod
    @abstractmethod
    def open(cls, **kwargs: Any) -> Driver:
        """Open the driver with keyword options (those of ``ferhal.open_driver``)."""

    @classmethod
    def has_serial_port(cls) -> bool:
        """True when one of the options is a serial port (so ``--allow-port-scheme`` applies)."""
        return any(o.type == "serial-port" for o in cls.options)

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """Add this driver's own command-line options to ``ferhal-drive NAME`` (from :attr:`options`)."""
        group = parser.add_argument_group(f"{cls.name} driver options")
        for opt in cls.options:
            opt.add_to(group)
        if cls.has_serial_port():
            group.add_argument(
                "--allow-port-scheme", action="append", default=[], metavar="NAME",
                help=f"also accept this pyserial URL scheme for the port (repeatable; default only device "
                     f"paths and {', '.join(s + '://' for s in SERIAL_SCHEMES)})",
            )

    @classmethod
    def open_from_args(cls, args: argparse.Namespace) -> Driver:
        """Open the driver from parsed ``ferhal-drive`` options (ports checked against the scheme allow-list)."""
        values = {o.name: getattr(args, o.dest) for o in cls.options}
        return cls.open(**cls.check_options(values, getattr(args, "allow_port_scheme", ()) or (), defaults=False))

    @classmethod
    def check_args(cls, args: argparse.Namespace) -> None:
        """Check parsed options that argparse cannot check alone (a port's scheme needs the allow-list)."""
        allowed = getattr(args, "allow_port_scheme", ()) or ()
        for opt in cls.options:
            value = getattr(args, opt.dest, None)
            if opt.type == "serial-port" and value is not None:
                check_serial_port(value, allowed, where=opt.flag)

    @classmethod
    def check_options(
        cls, values: Mapping[str, Any], allow_port_schemes: Iterable[str] = (), *, where: str = "options",
        defaults: bool = True,
    ) -> dict[str, Any]:
        """``values`` checked against the declared options: unknown or runner-managed keys, types, ranges.

        Returns the checked values (with the declared defaults filled in when ``defaults``); a
        ConfigError names the key and the rule otherwise.
        """
        if not isinstance(values, Mapping):
            raise ConfigError(f"{where}: must be a table of the {cls.name} driver's options")
        known = {o.name: o for o in cls.options}
        out: dict[str, Any] = {}
        for key, value in values.items():
            if key in RESERVED:
                raise ConfigError(
                    f"{where}.{key}: {key!r} is set by ferhal run itself, not by a driver option"
                    + (" (use the component's topic field)" if key == "topic" else "")
                    + (" (use the topology's broker)" if key == "broker" else "")
                )
            if key not in known:
                names = ", ".join(known) or "none"
                raise ConfigError(f"{where}.{key}: the {cls.name} driver has no option {key!r}; its options: {names}")
            out[key] = known[key].check(value, f"{where}.{key}", allow_port_schemes)
        for opt in cls.options:
            if opt.name not in out:
                if opt.required:
                    raise ConfigError(f"{where}: missing {opt.name!r}, which the {cls.name} driver needs ({opt.help})")
                if defaults:
                    out[opt.name] = opt.default
        return out

    @classmethod
    def option_args(cls, values: Mapping[str, Any], allow_port_schemes: Iterable[str] = ()) -> list[str]:
        """Checked option values as ``ferhal-drive`` flags, every value joined to its flag (``--port=X``)."""
        checked = cls.check_options(values, allow_port_schemes, defaults=False)
        out: list[str] = []
        for opt in cls.options:
            if opt.name in checked:
                out += opt.to_args(checked[opt.name])
        if cls.has_serial_port():
            out += [f"--allow-port-scheme={s}" for s in allow_port_schemes]
        return out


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


__all__ = ["Driver", "DriverPlugin", "ENTRY_POINT_GROUP", "Option", "available_drivers", "load_plugin", "open_driver"]
