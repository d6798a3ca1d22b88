"""The ``icub`` entry point: how ``ferhal.open_driver("icub", ...)`` and ``ferhal-drive icub`` open it."""

from __future__ import annotations

import argparse
from typing import Any, ClassVar

from ferhal.drivers import Driver, DriverPlugin

from .driver import open_icub_face


class IcubFacePlugin(DriverPlugin):
    """iCub classic face board over a serial port (9600 7E1, 3-byte ASCII commands)."""

    name: ClassVar[str] = "icub"
    default_topic: ClassVar[str] = "ferhal/expressions/icub"
    summary: ClassVar[str] = "iCub face board (eyebrow/mouth LEDs, eyelids) on a serial port"

    @classmethod
    def open(cls, **kwargs: Any) -> Driver:
        """Open with ``port`` (required) and the options of :func:`open_icub_face`."""
        return open_icub_face(**kwargs)

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """--port (required), --emotions, --mapping, --baud, --eyelids/--no-eyelids, --refresh."""
        g = parser.add_argument_group("icub face board")
        g.add_argument("--port", required=True,
                       help="serial device or pyserial URL (/dev/ttyACM0, socket://host:port, loop://)")
        g.add_argument("--emotions", metavar="emotions.ini", default=None,
                       help="the robot's own emotions.ini (default: icub-main's current table)")
        g.add_argument("--mapping", metavar="FILE", default=None,
                       help="TOML file overriding the category -> face mapping")
        g.add_argument("--baud", type=int, default=9600, help="line speed (default 9600)")
        g.add_argument("--eyelids", action=argparse.BooleanOptionalAction, default=True,
                       help="send eyelid (S) commands (default: on)")
        g.add_argument("--refresh", type=float, metavar="SECONDS", default=None,
                       help="rewrite the whole face every SECONDS (default: only changes)")

    @classmethod
    def open_from_args(cls, args: argparse.Namespace) -> Driver:
        """Open from parsed ``ferhal-drive icub`` options."""
        return open_icub_face(port=args.port, emotions=args.emotions, mapping=args.mapping, baud=args.baud,
                              eyelids=args.eyelids, refresh=args.refresh)
