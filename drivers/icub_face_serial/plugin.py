"""The ``icub`` entry point: how ``ferhal.open_driver("icub", ...)`` and ``ferhal-drive icub`` open it."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, ClassVar

from ferhal.drivers import Driver, DriverPlugin, Option
from ferhal.drivers.options import check_serial_port

from .driver import open_icub_face


class IcubFacePlugin(DriverPlugin):
    """iCub classic face board over a serial port (9600 7E1, 3-byte ASCII commands)."""

    name: ClassVar[str] = "icub"
    default_topic: ClassVar[str] = "ferhal/expressions/icub"
    summary: ClassVar[str] = "iCub face board (eyebrow/mouth LEDs, eyelids) on a serial port"
    options: ClassVar[tuple[Option, ...]] = (
        Option("port", "serial-port", required=True,
               help="serial device or pyserial URL (/dev/ttyACM0, socket://host:port, rfc2217://host:port, loop://)"),
        Option("emotions", "path", metavar="emotions.ini",
               help="the robot's own emotions.ini (default: icub-main's current table)"),
        Option("mapping", "path", metavar="FILE", help="TOML file overriding the category -> face mapping"),
        Option("baud", "int", default=9600, min=50, max=4_000_000, help="line speed in baud"),
        Option("eyelids", "bool", default=True, help="send eyelid (S) commands"),
        Option("refresh", "float", above=0, max=86_400, metavar="SECONDS",
               help="rewrite the whole face every SECONDS (default: only changes)"),
    )

    @classmethod
    def open(cls, allow_port_schemes: Iterable[str] = (), **kwargs: Any) -> Driver:
        """Open with ``port`` (required; device paths, socket://, rfc2217://, loop:// unless
        ``allow_port_schemes`` names more) and the options of :func:`open_icub_face`."""
        if isinstance(kwargs.get("port"), str):
            check_serial_port(kwargs["port"], allow_port_schemes)
        return open_icub_face(**kwargs)
