"""The thin I/O shell of the Pepper driver: ALLeds over libqi, with reconnect and colour restore."""

from __future__ import annotations

import logging
import threading
import time
import weakref
from collections import Counter
from collections.abc import Callable
from typing import Any
from urllib.parse import urlsplit

from ferhal.bus.status import clip
from ferhal.drivers import Driver
from ferhal.errors import ConfigError, DriverError, MissingExtraError
from ferhal.protocol.categories import Expression
from ferhal.shown import Shown

from .core import LedCall, LedConfig, LedPlanner

log = logging.getLogger("ferhal.drivers.pepper_leds")

#: protocol v1 status states (docs/PROTOCOL.md): offline, online, fault
OFFLINE, ONLINE, FAULT = 0, 1, 2
NAOQI_PORT = 9559
SERVICE = "ALLeds"
#: ALLeds calls awaiting an answer at most (NAOqi answers a fade when it ends); beyond, calls are
#: dropped and counted, and the colour is sent again once the robot answers
MAX_PENDING = 256


def import_qi() -> Any:
    """Import libqi's Python bindings, or say which extra brings them."""
    try:
        import qi
    except ImportError as exc:
        raise MissingExtraError(
            f"the Pepper driver needs libqi's Python bindings (package 'qi'), not installed ({exc}); "
            "install them with: pip install 'ferhal[naoqi]'"
        ) from exc
    qi.logging.setLevel(qi.logging.ERROR)
    return qi


def normalise_url(url: str) -> str:
    """``tcp://host:port``; a bare host gets ``tcp://`` and NAOqi's port 9559."""
    if not isinstance(url, str) or not url.strip():
        raise ConfigError(f"url: {url!r} is not a NAOqi URL: expected tcp://<robot-ip>:9559")
    text = url.strip()
    if "://" not in text:
        text = "tcp://" + text
    parts = urlsplit(text)
    if parts.scheme != "tcp" or not parts.hostname or parts.path not in ("", "/") or parts.query:
        raise ConfigError(f"url: {url!r} is not a NAOqi URL: expected tcp://<robot-ip>:9559")
    try:
        port = parts.port or NAOQI_PORT
    except ValueError:
        raise ConfigError(f"url: {url!r} has a bad port: expected tcp://<robot-ip>:9559") from None
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    return f"tcp://{host}:{port}"


class _Link:
    """One live connection: a qi session, its ALLeds proxy, and the Python callbacks handed to libqi."""

    def __init__(self, session: Any, leds: Any, groups: list[str]) -> None:
        self.session = session
        self.leds = leds
        self.groups = groups
        self.alive = True
        self.signal_link: Any = None
        self._handed: weakref.WeakSet[Callable[..., None]] = weakref.WeakSet()

    def hand(self, callback: Callable[..., None]) -> Callable[..., None]:
        """Remember (weakly) a callback given to libqi, so that close() can wait for qi to drop it."""
        self._handed.add(callback)
        return callback

    def close(self, timeout: float = 2.0) -> None:
        """Close the session, then wait (bounded) until libqi has dropped our callbacks.

        libqi frees them on its own threads a moment after close; if the interpreter is finalising
        by then, qi_python aborts the process. Waiting here keeps close() followed by exit safe.
        """
        self.alive = False
        try:
            if self.signal_link is not None:
                self.session.disconnected.disconnect(self.signal_link)
        except Exception as exc:
            log.debug("disconnecting the signal: %s", exc)
        try:
            self.session.close()
        except Exception as exc:  # closing a dead session may complain; nothing to do about it
            log.debug("closing qi session: %s", exc)
        deadline = time.monotonic() + timeout
        while len(self._handed) and time.monotonic() < deadline:
            time.sleep(0.002)


class PepperLeds(Driver):
    """Pepper's eye and shoulder LEDs over NAOqi: ``show(expression)`` fades them to the palette colour.

    Thread-safe. ``show()`` never waits for a fade or for the robot; when the robot goes away a
    background thread reconnects with exponential backoff and restores the colour it should show.
    """

    def __init__(
        self,
        url: str,
        config: LedConfig | None = None,
        *,
        timeout: float = 5.0,
        backoff: tuple[float, float] = (0.1, 5.0),
    ) -> None:
        self._qi = import_qi()
        self.url = normalise_url(url)
        self.config = config if config is not None else LedConfig()
        self.timeout = float(timeout)
        self._backoff = (float(backoff[0]), float(backoff[1]))
        if not self.timeout > 0:
            raise ConfigError(f"timeout: {timeout!r} must be a number of seconds > 0")
        if not 0 < self._backoff[0] <= self._backoff[1]:
            raise ConfigError(f"backoff: {backoff!r} must be (first, max) seconds with 0 < first <= max")
        self._send_lock = threading.Lock()  # orders whole shows/restores on the wire
        self._state_lock = threading.Lock()  # guards the fields below; held only briefly
        self._planner = LedPlanner(self.config)
        self._desired: int | None = None
        self._link: _Link | None = None
        self._status: tuple[int, str] = (OFFLINE, "connecting")
        self._closed = threading.Event()
        self._lost = threading.Event()
        #: counters: calls, call_errors, disconnects, reconnects, connect_failures
        self.stats: Counter[str] = Counter()
        self._stats_lock = threading.Lock()  # a leaf: nothing else is taken while it is held
        #: calls sent and not yet answered: id -> monotonic time sent (guarded by _stats_lock)
        self._pending: dict[int, float] = {}
        self._next_id = 0
        self._stalled = False  # calls were dropped: the colour must be sent again when answers come
        link = self._connect()  # raises: an unreachable robot or unknown groups fail the open
        with self._state_lock:
            self._link = link
            self._status = (ONLINE, f"connected to {self.url}")
        self._thread = threading.Thread(target=self._reconnect_loop, name="pepper-reconnect", daemon=True)
        self._thread.start()

    # -- the Driver API ---------------------------------------------------------------------------

    def show(self, expression: Expression | str | int) -> None:
        """Fade the groups to ``expression``'s colour; returns at once (no wait for the fade)."""
        colour = self.config.colour_for(Expression.parse(expression))
        if self._closed.is_set():
            raise DriverError(f"pepper driver for {self.url} is closed")
        with self._send_lock:
            with self._state_lock:
                self._desired = colour
                link = self._link
                if link is None or not link.alive:
                    return  # the reconnect thread restores the desired colour
                calls = self._planner.plan_colour(colour)
            self._issue(link, calls)
        if calls:
            log.info("%s: %s", Expression.parse(expression).name.lower(),
                     ", ".join(f"{c.args[0]} #{c.args[1]:06x}" for c in calls))

    def close(self) -> None:
        """Stop reconnecting and close the session; idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._lost.set()
        self._thread.join(timeout=self.timeout + self._backoff[1] + 1.0)
        with self._state_lock:
            link, self._link = self._link, None
            self._status = (OFFLINE, "closed")
        if link is not None:
            link.close()

    @property
    def status(self) -> tuple[int, str]:
        """(state, detail): 1 online, 2 fault with the reason, 0 offline once closed."""
        with self._state_lock:
            return self._status

    def last_shown(self) -> Shown | None:
        """The fadeRGB calls and the colour per group for the colour it shows now (for ferhal/shown)."""
        colour = self.desired
        if colour is None:
            return None
        calls = self.config.calls_for_colour(colour)
        return Shown(commands=tuple(f"{c.method} {c.args[0]} 0x{c.args[1]:06X} {c.args[2]:g}" for c in calls),
                     colours={str(c.args[0]): int(c.args[1]) for c in calls})

    @property
    def pending(self) -> int:
        """ALLeds calls sent and not answered yet (at most MAX_PENDING)."""
        with self._stats_lock:
            return len(self._pending)

    @property
    def desired(self) -> int | None:
        """The colour 0x00RRGGBB the LEDs should show (None before the first show)."""
        with self._state_lock:
            return self._desired

    # -- I/O --------------------------------------------------------------------------------------

    def _count(self, key: str) -> None:
        with self._stats_lock:
            self.stats[key] += 1

    def _wait(self, future: Any, what: str) -> Any:
        """The value of a qi future within the timeout, or a DriverError naming ``what``."""
        future.wait(int(self.timeout * 1000))
        if not future.isFinished():
            try:
                future.cancel()
            except Exception as exc:
                log.debug("cancel %s: %s", what, exc)
            raise DriverError(f"{what}: no answer from {self.url} within {self.timeout:g} s")
        if future.hasError():
            raise DriverError(f"{what}: {_first_line(future.error())}")
        return future.value()

    def _connect(self) -> _Link:
        """Open a session, get ALLeds and check the groups; DriverError/ConfigError if not possible."""
        session = self._qi.Session()
        try:
            self._wait(session.connect(self.url, _async=True), f"cannot connect to NAOqi at {self.url}")
            leds = self._wait(session.service(SERVICE, _async=True), f"no {SERVICE} service at {self.url}")
            groups = _group_names(
                self._wait(leds.listGroups(_async=True), f"{SERVICE}.listGroups at {self.url}"), self.url
            )
        except BaseException:
            _close_quietly(session)
            raise
        unknown = [g for g in self.config.groups if g not in groups]  # groups: checked strings
        if unknown:
            _close_quietly(session)
            raise ConfigError(
                f"groups: {', '.join(repr(g) for g in unknown)} not among the LED groups of {self.url} "
                f"(listGroups: {', '.join(sorted(groups))})"
            )
        link = _Link(session, leds, groups)
        link.signal_link = session.disconnected.connect(
            link.hand(lambda reason, link=link: self._on_disconnected(link, str(reason)))
        )
        if not session.isConnected():  # went away before the signal was hooked: no signal will come
            link.close()
            raise DriverError(f"cannot connect to NAOqi at {self.url}: disconnected while connecting")
        return link

    def _issue(self, link: _Link, calls: list[LedCall]) -> None:
        """Send ``calls`` asynchronously; a failure is logged and counted, never raised.

        At most MAX_PENDING calls wait for an answer: a robot that stops answering gets no more
        (they are dropped and counted), the status says so, and the colour is sent again later.
        """
        for call in calls:
            with self._stats_lock:
                if len(self._pending) >= MAX_PENDING:
                    self.stats["calls_dropped"] += 1
                    dropped = True
                else:
                    dropped = False
                    self.stats["calls"] += 1
                    cid = self._next_id
                    self._next_id += 1
                    self._pending[cid] = time.monotonic()
            if dropped:
                self._on_stalled(link)
                continue
            try:
                future = getattr(link.leds, call.method)(*call.args, _async=True)
            except Exception as exc:
                self._answered(cid)
                self._on_call_error(link, call, str(exc))
                continue
            future.addCallback(link.hand(lambda f, call=call, cid=cid: self._on_done(link, call, f, cid)))

    def _answered(self, cid: int) -> None:
        with self._stats_lock:
            self._pending.pop(cid, None)

    def _on_done(self, link: _Link, call: LedCall, future: Any, cid: int = -1) -> None:
        self._answered(cid)
        if future.hasError():
            self._on_call_error(link, call, _first_line(future.error()))

    def _on_stalled(self, link: _Link) -> None:
        """Calls are being dropped: say so (once) and forget what the LEDs show, to resend later."""
        with self._state_lock:
            self._planner.forget()
            if self._stalled or not link.alive or self._closed.is_set():
                return
            self._stalled = True
            self._status = (FAULT, f"{SERVICE} at {self.url} is not answering: {MAX_PENDING} calls waiting; "
                                   "dropping LED commands")
        log.warning("%s at %s is not answering: %d calls waiting; dropping LED commands", SERVICE, self.url,
                    MAX_PENDING)

    def _watch_answers(self) -> None:
        """Background, every second: a fault when the oldest call waits too long; back online (and the
        colour sent again) once every call is answered."""
        now = time.monotonic()
        with self._stats_lock:
            oldest = min(self._pending.values(), default=None)
            waiting = len(self._pending)
        limit = self.timeout + self.config.fade
        with self._state_lock:
            link = self._link
            if link is None or not link.alive or self._closed.is_set():
                return
            if oldest is not None and now - oldest > limit:
                if self._status[0] == ONLINE:
                    self._status = (FAULT, f"{SERVICE} at {self.url} is not answering: {waiting} calls waiting "
                                           f"for more than {limit:g} s")
                    log.warning("%s", self._status[1])
                return
            if self._status[0] != FAULT or waiting:
                return
            self._stalled = False
            self._status = (ONLINE, f"{SERVICE} at {self.url} answers again")
            desired = self._desired
        log.info("%s at %s answers again; restoring colour", SERVICE, self.url)
        if desired is not None:
            with self._send_lock:
                with self._state_lock:
                    calls = self._planner.plan_colour(desired)
                self._issue(link, calls)

    def _on_call_error(self, link: _Link, call: LedCall, reason: str) -> None:
        if self._closed.is_set() or not link.alive:
            log.debug("ALLeds.%s%r ended with the session: %s", call.method, call.args, reason)
            return
        self._count("call_errors")
        log.warning("ALLeds.%s%r failed: %s", call.method, call.args, reason)
        connected = False
        try:
            connected = bool(link.session.isConnected())
        except Exception as exc:
            log.debug("isConnected: %s", exc)
        if not connected:
            self._on_disconnected(link, reason)
        else:
            with self._state_lock:
                self._planner.forget()  # the robot refused it; let the next show try again

    def _on_disconnected(self, link: _Link, reason: str) -> None:
        """Called from qi's thread (or a failed call): mark the link dead and wake the reconnector."""
        with self._state_lock:
            if not link.alive or self._link is not link:
                return
            link.alive = False
            self._planner.forget()
            if not self._closed.is_set():
                self._status = (FAULT, clip(f"lost {self.url}: {reason}; retrying every {self._backoff[1]:g} s"))
        self._count("disconnects")
        log.debug("lost NAOqi at %s: %s", self.url, reason)  # ferhal-drive logs the status change
        self._lost.set()

    def _reconnect_loop(self) -> None:
        """Background: wait for a lost link, then reconnect with exponential backoff and restore."""
        while not self._closed.is_set():
            self._lost.wait(timeout=1.0)
            if self._closed.is_set():
                return
            with self._state_lock:
                link = self._link
                alive = link is not None and link.alive
            if alive:
                self._lost.clear()
                self._watch_answers()
                continue
            self._lost.clear()
            if link is not None:
                link.close()
            self._reconnect()

    def _reconnect(self) -> None:
        delay = self._backoff[0]
        while not self._closed.is_set():
            try:
                link = self._connect()
            except Exception as exc:  # FerhalError, or a robot answering nonsense: keep retrying
                self._count("connect_failures")  # the status changed once, at the loss: not per attempt
                log.debug("reconnect to %s failed: %s; retrying in %.1f s", self.url, exc, delay)
                self._closed.wait(delay)
                delay = min(delay * 2, self._backoff[1])
                continue
            with self._send_lock:
                with self._state_lock:
                    if self._closed.is_set():
                        link.close()
                        return
                    self._link = link
                    self._planner.forget()
                    self._stalled = False
                    calls = self._planner.plan_colour(self._desired) if self._desired is not None else []
                with self._stats_lock:
                    self._pending.clear()  # the old session's calls: answered or not, they are gone
                    self._status = (ONLINE, f"reconnected to {self.url}")
                self._count("reconnects")
                log.debug("reconnected to %s; restoring colour", self.url)
                self._issue(link, calls)
            return


def _group_names(value: Any, url: str) -> list[str]:
    """listGroups' answer as a list of names; a DriverError when it is not a list of strings."""
    if not isinstance(value, list | tuple) or not all(isinstance(g, str) for g in value):
        shown = repr(value)
        shown = shown if len(shown) <= 80 else shown[:77] + "..."
        raise DriverError(
            f"{SERVICE}.listGroups at {url} answered {shown}: expected a list of group names (strings); "
            "is this a NAOqi robot?"
        )
    return list(value)


def _first_line(text: Any) -> str:
    """qi error texts carry a Python traceback after the first line; keep the message."""
    lines = [ln for ln in str(text).strip().splitlines() if ln.strip()]
    return lines[0] if lines else str(text)


def _close_quietly(session: Any) -> None:
    try:
        session.close()
    except Exception as exc:
        log.debug("closing qi session: %s", exc)


__all__ = ["FAULT", "NAOQI_PORT", "OFFLINE", "ONLINE", "PepperLeds", "import_qi", "normalise_url"]
