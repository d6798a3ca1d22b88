"""The I/O shell of the YARP face driver: sends the plan's bottles, notices loss, reconnects, restores.

``show()`` sends what changed at once when connected; otherwise it records the wanted face. A
background thread watches the connection (an idle socket that closes means the module went away),
reconnects with backoff (asking the name server again, so a restarted module on a new TCP port is
found), and restores the whole wanted face. ``[fail]`` replies are faults, logged once per change.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

from ferhal.drivers import Driver
from ferhal.drivers.icub_face_serial.driver import Backoff
from ferhal.drivers.icub_face_serial.emotions import EmotionTable, load_emotions
from ferhal.drivers.icub_face_serial.mapping import FaceMapping, resolve_mapping
from ferhal.errors import ConfigError, DriverError, FerhalError
from ferhal.protocol import State
from ferhal.protocol.categories import Expression
from ferhal.yarp import Connection, NameServer, Vocab, check_port_name, to_text
from ferhal.yarp.conf import find_server, parse_server

from .plan import Target, YarpFacePlan

log = logging.getLogger(__name__)

OFFLINE, ONLINE, FAULT = State.OFFLINE, State.ONLINE, State.FAULT
DEFAULT_PORTS = {"emotions": "/icub/face/emotions/in", "raw": "/icub/face/raw/in"}
#: pause between bottles to a raw port, as emotionInterface leaves (docs/YARP.md)
RAW_GAP = 0.001


class IcubYarpDriver(Driver):
    """An iCub face behind YARP: emotionInterface's RPC port, or the face raw port; thread-safe."""

    def __init__(
        self,
        port: str | None = None,
        *,
        mode: str = "emotions",
        yarp_server: str | NameServer | None = None,
        emotions: str | Path | EmotionTable | None = None,
        mapping: str | Path | FaceMapping | None = None,
        commands: str = "names",
        eyelids: bool = True,
        timeout: float = 2.0,
        poll: float = 0.2,
        backoff: Backoff | None = None,
    ) -> None:
        self.plan = YarpFacePlan(resolve_mapping(mapping), load_emotions(emotions), mode=mode,
                                 commands=commands, eyelids=eyelids)
        self.mode = mode
        self.port = check_port_name(port or DEFAULT_PORTS[mode])
        if isinstance(yarp_server, str):
            server = parse_server(yarp_server, "yarp_server")
        else:
            server = yarp_server or find_server()
        self.poll = poll
        self.backoff = backoff or Backoff(initial=0.1, maximum=2.0)
        self.conn = Connection(self.port, server, timeout=timeout)
        self._cond = threading.Condition(threading.RLock())
        self._closed = False
        self._lost: str | None = None
        self._attempt = 0
        self._state: State = OFFLINE
        self._detail = "not opened"
        self._warned: set[str] = set()
        self.stats = {"messages": 0, "failures": 0, "losses": 0, "reconnects": 0}
        for name in self.plan.unknown:
            log.warning("emotion %r is not in %s: it is sent by name only, and emotionInterface answers "
                        "[ok] to `set all %s` even when its own emotions.ini lacks it (and then shows nothing)",
                        name, self.plan.emotions.source, name)
        try:
            contact = self.conn.connect()
        except FerhalError as exc:
            raise DriverError(f"{exc}") from exc
        self._set_status(ONLINE, self._online(contact.host, contact.port))
        self._worker = threading.Thread(target=self._run, name=f"icub-yarp {self.port}", daemon=True)
        self._worker.start()

    # -- public API -------------------------------------------------------------------------------

    def show(self, expression: Expression | str | int) -> None:
        """Show ``expression``: send the parts that changed (or remember them while the port is away)."""
        expr = Expression.parse(expression)
        with self._cond:
            if self._closed:
                raise DriverError(f"YARP port {self.port}: driver is closed")
            targets = self.plan.plan(expr)
            if self._lost is None:
                self._send(targets)

    @property
    def status(self) -> tuple[int, str]:
        """(state, detail): 1 online, 2 fault (lost and reconnecting, or a [fail] reply), 0 offline."""
        with self._cond:
            return (self._state, self._detail)

    @property
    def face(self) -> dict[str, str]:
        """The wanted face, part -> raw command or emotion name."""
        with self._cond:
            return {p: t.text if t.code is not None else str(t.emotion) for p, t in self.plan.wanted.items()}

    def close(self) -> None:
        """Stop the worker and close the connection (never sending quit); idempotent."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        if self._worker is not threading.current_thread():
            self._worker.join(timeout=self.conn.timeout + 5)
        with self._cond:
            self.conn.close()
            self._set_status(OFFLINE, f"YARP port {self.port} closed")

    # -- internals (lock held) ----------------------------------------------------------------------

    def _online(self, host: str, port: int) -> str:
        what = "emotionInterface RPC" if self.mode == "emotions" else "face raw port"
        return f"YARP port {self.port} at {host}:{port} ({what}, name server {self.conn.server})"

    def _set_status(self, state: State, detail: str) -> None:
        if (state, detail) != (self._state, self._detail):
            log.log(logging.WARNING if state == FAULT else logging.INFO, "%s", detail)
        self._state, self._detail = state, detail[:256]

    def _send(self, targets: list[Target]) -> bool:
        """Send the messages for ``targets``; False when the connection was lost."""
        failed = None
        for i, (bottle, covers) in enumerate(self.plan.messages(targets)):
            try:
                if self.mode == "raw":
                    if i:
                        time.sleep(RAW_GAP)
                    self.conn.write(bottle)
                    reply = None
                else:
                    reply = self.conn.rpc(bottle)
            except FerhalError as exc:  # YarpError, or NameServerError while reconnecting lazily
                self._lose(str(exc))
                return False
            self.stats["messages"] += 1
            text = to_text(bottle)
            if reply is not None and (not reply or reply[0] != Vocab("ok")):
                self.stats["failures"] += 1
                failed = failed or f"emotionInterface {self.port} answered {to_text(reply)[:80]!r} to {text!r}"
                continue
            if bottle[:2] == ["set", "all"] and bottle[2] in self.plan.unknown and bottle[2] not in self._warned:
                self._warned.add(bottle[2])
                log.warning("sent %r: emotionInterface answers [ok] to set all with any name; if the face did not "
                            "change, %r is not in the robot's emotions.ini", text, bottle[2])
            log.debug("sent %r", text)
            self.plan.mark_shown(covers)
        if failed is not None:
            self._set_status(FAULT, failed)
        elif self._state != ONLINE and self.conn.contact is not None:
            self._set_status(ONLINE, self._online(self.conn.contact.host, self.conn.contact.port))
        return True

    def _lose(self, reason: str) -> None:
        if self._lost is None:
            self.stats["losses"] += 1
        self._lost = reason
        self.plan.forget()
        self.conn.close()
        self._set_status(FAULT, f"YARP port {self.port} lost ({reason}); reconnecting")
        self._cond.notify_all()  # wake the worker now, not after its poll period: it reconnects

    # -- the worker thread ----------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while True:
                with self._cond:
                    if self._closed:
                        return
                    lost = self._lost
                if lost is None:
                    with self._cond:
                        self._cond.wait(self.poll)
                        if not self._closed and self._lost is None and not self.conn.alive():
                            self._lose("the port closed the connection")
                else:
                    self._reconnect()
        except Exception:  # pragma: no cover - a bug here must not leave a silent driver
            log.exception("icub-yarp driver worker crashed")
            with self._cond:
                self._set_status(FAULT, f"YARP port {self.port}: driver worker crashed (see log)")

    def _reconnect(self) -> None:
        with self._cond:
            self._attempt += 1
            self._cond.wait_for(lambda: self._closed, timeout=self.backoff.delay(self._attempt))
            if self._closed:
                return
        try:
            contact = self.conn.connect()  # asks the name server again
        except FerhalError as exc:  # YarpError, NameServerError (name server down), ConfigError
            with self._cond:
                self._set_status(FAULT, f"YARP port {self.port} lost ({self._lost}); reconnect failed: {exc}")
            return
        with self._cond:
            if self._closed:
                return
            self._lost = None
            self._attempt = 0
            self.stats["reconnects"] += 1
            self.plan.forget()
            self._set_status(ONLINE, self._online(contact.host, contact.port))
            self._send(self.plan.full())


def open_icub_yarp(**kwargs: Any) -> IcubYarpDriver:
    """Build a driver from flat keyword options (``port``, ``mode``, ``yarp_server``, ``mapping``, ...)."""
    allowed = {"port", "mode", "yarp_server", "emotions", "mapping", "commands", "eyelids", "timeout", "poll",
               "backoff"}
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise ConfigError(f"icub-yarp driver: unknown option(s) {', '.join(unknown)}: allowed are "
                          f"{', '.join(sorted(allowed))}")
    return IcubYarpDriver(**{k: v for k, v in kwargs.items() if v is not None})
