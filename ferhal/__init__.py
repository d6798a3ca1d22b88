"""ferhal: hardware-abstraction drivers for robot facial expressions.

The public API: :class:`Expression`, :class:`FerhalError`, :func:`connect` (the bus, by URL)
and :func:`open_driver` (a robot, by driver name).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ferhal.protocol.categories import Expression
from ferhal.protocol.errors import FerhalError, FramingError, ProtocolError

from .errors import ConfigError, DriverError, ModelError

if TYPE_CHECKING:
    from ferhal.drivers import Driver

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "DriverError",
    "Expression",
    "FerhalError",
    "FramingError",
    "ModelError",
    "ProtocolError",
    "connect",
    "open_driver",
]


def connect(url: str = "mqtt://127.0.0.1:1883", **kwargs: Any) -> Any:
    """Connect to the bus at ``url`` (``mqtt://``, ``mqtts://``, ``user:password@`` allowed)."""
    from ferhal.bus import connect as _connect

    return _connect(url, **kwargs)


def open_driver(name: str, **kwargs: Any) -> Driver:
    """Open the robot driver registered as ``name`` in the ``ferhal.drivers`` entry-point group."""
    from ferhal.drivers import open_driver as _open

    return _open(name, **kwargs)
