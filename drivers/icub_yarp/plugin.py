"""The ``icub-yarp`` entry point: how ``ferhal.open_driver("icub-yarp")`` and ``ferhal-drive icub-yarp`` open it."""

from __future__ import annotations

from typing import Any, ClassVar

from ferhal.drivers import Driver, DriverPlugin, Option

from .driver import open_icub_yarp


class IcubYarpPlugin(DriverPlugin):
    """An iCub face through YARP: emotionInterface's RPC port or the face raw port (docs/YARP.md)."""

    name: ClassVar[str] = "icub-yarp"
    default_topic: ClassVar[str] = "ferhal/expressions/icub"
    summary: ClassVar[str] = "iCub face through YARP (emotionInterface RPC, or bottles to the face raw port)"
    options: ClassVar[tuple[Option, ...]] = (
        Option("port", "str", metavar="NAME",
               help="YARP port name (default /icub/face/emotions/in, or /icub/face/raw/in with --mode raw; "
                    "/icubSim/face/... in simulation)"),
        Option("mode", "str", default="emotions", metavar="emotions|raw",
               help="emotions: RPC to emotionInterface; raw: one-string bottles to a face raw port"),
        Option("yarp_server", "str", metavar="HOST:PORT", help="the YARP name server (default: from yarp.conf)"),
        Option("commands", "str", default="names", metavar="names|raw",
               help="emotions mode: send emotion names (set all/leb/reb/mou/eli) or ferhal's own codes (set raw)"),
        Option("emotions", "path", metavar="emotions.ini",
               help="the robot's own emotions.ini (default: icub-main's current table)"),
        Option("mapping", "path", metavar="FILE", help="TOML file overriding the category -> face mapping"),
        Option("eyelids", "bool", default=True, help="set the eyelids too"),
        Option("timeout", "float", default=2.0, above=0, max=3600, metavar="SECONDS",
               help="how long to wait for a reply or an ack"),
    )

    @classmethod
    def open(cls, **kwargs: Any) -> Driver:
        """Open with the options of :func:`open_icub_yarp` (``port`` is a YARP port name, not a serial URL)."""
        return open_icub_yarp(**kwargs)
