"""``yarp-forward`` components: an expressions topic as bridge bottles on a YARP port, or the reverse.

``direction = "to-yarp"``: every ExpressionMessage on ``topic`` is written (``~D``) to the YARP port
``port`` (a module's input, found through the name server; reconnected when it comes back).
``direction = "from-yarp"``: ferhal registers the input port ``port``; every bridge bottle that a
YARP module writes there is published on ``topic``. The bottle is :mod:`ferhal.yarp.bridge`'s.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter
from typing import Any

from ferhal.errors import FerhalError
from ferhal.protocol import ExpressionMessage
from ferhal.yarp import Connection, YarpError
from ferhal.yarp.bottle import BottleError, Item, to_text
from ferhal.yarp.bridge import from_bottle, to_bottle
from ferhal.yarp.conf import find_server, parse_server
from ferhal.yarp.server import InputPort

log = logging.getLogger(__name__)


class YarpForward:
    """One running bridge; ``start()`` and ``stop()``, counters in ``stats``."""

    def __init__(self, bus: Any, *, direction: str, topic: str, port: str, yarp_server: str = "",
                 source: str = "yarp", label: str = "yarp-forward") -> None:
        self.bus, self.direction, self.topic, self.port_name = bus, direction, topic, port
        self.server = parse_server(yarp_server, "yarp_server") if yarp_server else find_server()
        self.source = source
        self.label = label
        self.stats: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._seq = 0
        self._sub: Any = None
        self._conn: Connection | None = None
        self._in: InputPort | None = None
        self._failing = False

    def start(self) -> YarpForward:
        if self.direction == "to-yarp":
            self._conn = Connection(self.port_name, self.server)
            self._sub = self.bus.subscribe(self.topic, self._to_yarp)
            log.info("%s: %s -> YARP %s (name server %s)", self.label, self.topic, self.port_name, self.server)
        else:
            self._in = InputPort(self.port_name, self.server, self._from_yarp)
            log.info("%s: YARP %s -> %s (name server %s)", self.label, self.port_name, self.topic, self.server)
        return self

    def _to_yarp(self, _topic: str, msg: object) -> None:
        if not isinstance(msg, ExpressionMessage):
            self.stats["skipped"] += 1
            return
        assert self._conn is not None
        bottle = to_bottle(msg)
        with self._lock:
            try:
                self._conn.write(bottle)
            except (YarpError, FerhalError) as exc:
                self.stats["failed"] += 1
                if not self._failing:
                    log.warning("%s: %s (retrying with the next message)", self.label, exc)
                self._failing = True
                return
            if self._failing:
                log.info("%s: writing to YARP %s again", self.label, self.port_name)
            self._failing = False
            self.stats["forwarded"] += 1

    def _from_yarp(self, bottle: list[Item]) -> None:
        with self._lock:
            self._seq = (self._seq + 1) & 0xFFFFFFFF
            seq = self._seq
        try:
            msg = from_bottle(bottle, self.source, seq)
        except (BottleError, FerhalError) as exc:
            self.stats["bad"] += 1
            log.warning("%s: dropped %r: %s", self.label, to_text(bottle)[:80], exc)
            return
        self.bus.publish(self.topic, msg)
        self.stats["forwarded"] += 1

    def stop(self) -> None:
        if self._sub is not None:
            self._sub.cancel()
        if self._conn is not None:
            self._conn.close()
        if self._in is not None:
            self._in.close()
