"""The thin I/O shell: writes the planner's commands to the serial line, notices loss, reconnects, restores.

One background thread per driver watches the port (a read that fails means the device went
away), reopens it with bounded exponential backoff, restores the wanted face, and performs the
optional periodic full refresh. ``show()`` never blocks on a missing device: it records the
wanted face, which is written as soon as the port is back.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import serial

from ferhal.bus.status import clip, describe
from ferhal.drivers import Driver
from ferhal.errors import ConfigError, DriverError
from ferhal.protocol import State
from ferhal.protocol.categories import Expression
from ferhal.shown import Shown

from .commands import Command, order
from .core import FacePlanner
from .emotions import EmotionTable, load_emotions
from .line import LineSettings, open_serial
from .mapping import FaceMapping, resolve_mapping

log = logging.getLogger(__name__)

OFFLINE, ONLINE, FAULT = State.OFFLINE, State.ONLINE, State.FAULT


@dataclass(frozen=True)
class Backoff:
    """Reconnect delays: ``initial`` doubling up to ``maximum`` s; stop after ``attempts`` (None: never)."""

    initial: float = 0.05
    maximum: float = 2.0
    attempts: int | None = None

    def __post_init__(self) -> None:
        if not 0 < self.initial <= self.maximum:
            raise ConfigError(
                f"reconnect delays {self.initial!r}..{self.maximum!r}: need 0 < initial <= maximum"
            )
        if self.attempts is not None and self.attempts < 1:
            raise ConfigError(f"reconnect attempts = {self.attempts!r}: must be >= 1 or None (forever)")

    def delay(self, attempt: int) -> float:
        """Seconds to wait before reconnect attempt number ``attempt`` (1-based)."""
        return min(self.maximum, self.initial * 2 ** min(attempt - 1, 30))


class IcubFaceDriver(Driver):
    """An iCub classic face board on a serial port (any pyserial URL); thread-safe, a context manager."""

    def __init__(
        self,
        port: str,
        *,
        emotions: str | Path | EmotionTable | None = None,
        mapping: str | Path | FaceMapping | None = None,
        eyelids: bool = True,
        refresh: float | None = None,
        line: LineSettings | None = None,
        backoff: Backoff | None = None,
        watch: bool = True,
        opener: Callable[[str, LineSettings], serial.SerialBase] = open_serial,
    ) -> None:
        if not isinstance(port, str) or not port:
            raise ConfigError(f"port = {port!r}: must be a device path or pyserial URL such as /dev/ttyACM0")
        if refresh is not None and (not isinstance(refresh, int | float) or refresh <= 0):
            raise ConfigError(f"refresh = {refresh!r}: must be a positive number of seconds or None")
        self.url = port
        self.line = line or LineSettings()
        self.backoff = backoff or Backoff()
        self.refresh = float(refresh) if refresh is not None else None
        self.watch = watch
        self.planner = FacePlanner(resolve_mapping(mapping), load_emotions(emotions), eyelids=eyelids)
        self._opener = opener
        self._cond = threading.Condition(threading.RLock())
        self._closed = False
        self._broken: str | None = None  # set by a failed write; the worker then drops the port
        self._loss = ""  # why the port was last lost
        self._state: State = OFFLINE
        self._detail = "not opened"
        self._attempt = 0
        self._last_full = time.monotonic()
        #: counters for status pages and tests
        self.stats = {"commands": 0, "bytes": 0, "losses": 0, "reconnects": 0, "reconnect_attempts": 0,
                      "refreshes": 0, "rx_bytes": 0}
        self._ser: serial.SerialBase | None = opener(port, self.line)
        self._set_status(ONLINE, self._online_detail())
        self._worker = threading.Thread(target=self._run, name=f"icub-face {port}", daemon=True)
        self._worker.start()

    # -- public API -------------------------------------------------------------------------

    def show(self, expression: Expression | str | int) -> None:
        """Show ``expression``: write the parts whose code changed (or remember it while the port is down)."""
        expr = Expression.parse(expression)
        with self._cond:
            if self._closed:
                raise DriverError(f"serial port {self.url}: driver is closed")
            commands = self.planner.plan(expr)
            if self._ser is not None and self._broken is None:
                if commands and self._write(commands):
                    log.info("%s: %s", expr.name.lower(), " ".join(c.text for c in commands))
            else:
                log.debug("%s: remembered while %s is away", expr.name.lower(), self.url)

    def commands_for(self, expression: Expression | str | int) -> list[Command]:
        """The full command sequence ``expression`` sends (no I/O)."""
        return self.planner.commands_for(expression)

    def last_shown(self) -> Shown:
        """The board commands that give the face it shows now, every part in wire order (for ferhal/shown)."""
        with self._cond:
            return Shown(commands=tuple(c.text for c in order(dict(self.planner.wanted))))

    @property
    def status(self) -> tuple[int, str]:
        """(state, detail): 1 online, 2 fault (device lost, retrying), 0 offline (closed)."""
        with self._cond:
            return (self._state, self._detail)

    @property
    def face(self) -> dict[str, int]:
        """The part codes the board should be showing now."""
        with self._cond:
            return dict(self.planner.wanted)

    def close(self) -> None:
        """Stop the worker and release the port; idempotent."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
            ser = self._ser
        if ser is not None:
            _cancel_read(ser)
        if self._worker is not threading.current_thread():
            self._worker.join(timeout=self.line.poll + self.line.write_timeout + 5)
        with self._cond:
            self._drop_port()
            self._set_status(OFFLINE, f"serial port {self.url} closed")

    def __enter__(self) -> IcubFaceDriver:
        return self

    # -- internals (call with the lock held) ---------------------------------------------------

    def _online_detail(self) -> str:
        return f"serial port {self.url} open ({self.line.label})"

    def _set_status(self, state: State, detail: str) -> None:
        """Change the status; whoever publishes it (ferhal-drive) logs it, once per change."""
        detail = clip(detail)
        if (state, detail) != (self._state, self._detail):
            log.debug("status %s", describe(state, detail))
        self._state, self._detail = state, detail

    def _write(self, commands: list[Command]) -> bool:
        ser = self._ser
        assert ser is not None
        try:
            for i, command in enumerate(commands):
                if i and self.line.gap:
                    time.sleep(self.line.gap)
                data = command.encode()
                written = ser.write(data)
                if written is not None and written != len(data):
                    raise serial.SerialException(f"short write ({written} of {len(data)} bytes)")
                if self.line.drain:
                    ser.flush()
                self.planner.mark_shown(command)
                self.stats["commands"] += 1
                self.stats["bytes"] += len(data)
        except (serial.SerialException, OSError, ValueError, TypeError, AttributeError) as exc:
            self._lost(f"write failed: {exc}")
            return False
        return True

    def _write_full(self) -> bool:
        commands = self.planner.full()
        if self._write(commands):
            self._last_full = time.monotonic()
            return True
        return False

    def _lost(self, reason: str) -> None:
        if self._broken is not None or self._ser is None:
            return
        self._broken = reason
        self._loss = reason
        self.stats["losses"] += 1
        self.planner.forget()
        self._set_status(FAULT, f"serial port {self.url} lost ({reason}); retrying every {self.backoff.maximum:g} s")
        _cancel_read(self._ser)
        self._cond.notify_all()

    def _drop_port(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass

    # -- the worker thread ------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while True:
                with self._cond:
                    if self._closed:
                        return
                    if self._broken is not None:
                        self._drop_port()
                        self._broken = None
                    ser = self._ser
                if ser is None:
                    if not self._reconnect():
                        return
                else:
                    self._watch(ser)
                    self._maybe_refresh()
                    with self._cond:
                        if self._broken is None and self._ser is ser:
                            self._attempt = 0  # the port survived a poll: back off from the start
        except Exception:  # pragma: no cover - a bug here must not leave a silent driver
            log.exception("icub face driver worker crashed")
            with self._cond:
                self._set_status(FAULT, f"serial port {self.url}: driver worker crashed (see log)")

    def _watch(self, ser: serial.SerialBase) -> None:
        """Wait one poll period; a read error or EOF means the device is gone (the board sends nothing)."""
        if not self.watch:
            with self._cond:
                if not self._closed and self._broken is None:
                    self._cond.wait(timeout=self._wait_time())
            return
        try:
            data = ser.read(max(1, ser.in_waiting))
        except (serial.SerialException, OSError, ValueError, TypeError, AttributeError) as exc:
            with self._cond:
                if self._ser is ser and not self._closed:
                    self._lost(f"read failed: {exc}")
            return
        if data:
            with self._cond:
                self.stats["rx_bytes"] += len(data)

    def _wait_time(self) -> float:
        if self.refresh is None:
            return self.line.poll
        return max(0.0, min(self.line.poll, self._last_full + self.refresh - time.monotonic()))

    def _maybe_refresh(self) -> None:
        if self.refresh is None:
            return
        with self._cond:
            if self._closed or self._ser is None or self._broken is not None:
                return
            if time.monotonic() - self._last_full >= self.refresh:
                if self.planner.wanted:
                    self.stats["refreshes"] += 1
                    self._write_full()
                else:
                    self._last_full = time.monotonic()

    def _reconnect(self) -> bool:
        """One reconnect attempt after its backoff delay; False when the worker should stop."""
        with self._cond:
            self._attempt += 1
            self.stats["reconnect_attempts"] += 1
            attempt = self._attempt
            limit = self.backoff.attempts
            if limit is not None and attempt > limit:
                self._set_status(
                    FAULT, f"serial port {self.url} lost; gave up after {limit} reconnect attempts"
                )
                return False
            self._cond.wait_for(lambda: self._closed, timeout=self.backoff.delay(attempt))
            if self._closed:
                return False
        try:
            ser = self._opener(self.url, self.line)
        except (DriverError, ConfigError) as exc:  # the status stays as it is: one change, not one per try
            log.debug("serial port %s: reconnect %d failed: %s", self.url, attempt, exc.__cause__ or exc)
            return True
        with self._cond:
            if self._closed:
                ser.close()
                return False
            self._ser = ser
            self.stats["reconnects"] += 1
            self.planner.forget()
            self._set_status(ONLINE, self._online_detail())
            if self.planner.wanted and self._write_full():
                log.info("restored the face: %s", " ".join(c.text for c in self.planner.full()))
        return True


def _cancel_read(ser: serial.SerialBase) -> None:
    """Wake a read blocked on ``ser`` (posix ports support it; URL handlers may not)."""
    cancel = getattr(ser, "cancel_read", None)
    if cancel is not None:
        try:
            cancel()
        except (serial.SerialException, OSError, ValueError, AttributeError):
            pass


def open_icub_face(**kwargs: Any) -> IcubFaceDriver:
    """Build a driver from flat keyword options (``port``, ``emotions``, ``mapping``, ``baud``, ... )."""
    kw = dict(kwargs)
    if "port" not in kw:
        raise ConfigError("port: required (a device path or pyserial URL such as /dev/ttyACM0 or loop://)")
    line_kw = {k: kw.pop(k) for k in list(kw) if k in LineSettings.field_names()}
    if "baud" in kw:
        baud = kw.pop("baud")
        if baud is not None:
            line_kw["baudrate"] = baud
    backoff_kw = {k[len("reconnect_"):]: kw.pop(k) for k in list(kw) if k.startswith("reconnect_")}
    allowed = {"port", "emotions", "mapping", "eyelids", "refresh", "watch"}
    unknown = sorted(set(kw) - allowed)
    if unknown:
        raise ConfigError(
            f"icub driver: unknown option(s) {', '.join(unknown)}: allowed are "
            f"{', '.join(sorted(allowed | {'baud'} | LineSettings.field_names()))}, reconnect_initial, "
            "reconnect_maximum, reconnect_attempts"
        )
    try:
        backoff = Backoff(**backoff_kw)
    except TypeError as exc:
        raise ConfigError(f"icub driver: bad reconnect option: {exc}") from exc
    return IcubFaceDriver(line=LineSettings(**line_kw), backoff=backoff, **kw)
