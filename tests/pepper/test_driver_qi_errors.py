"""The Pepper driver's handlers for what libqi reports: refused calls, calls that fail with the session,
proxies that raise, sessions that drop while connecting, closes that complain, connects that never answer.

libqi runs answer callbacks on its own threads (untraced, and racy to provoke); here a small stand-in for
libqi's client API (Session, Future, the ALLeds proxy) answers in the test thread, scripted per test, and
the checks are what a user sees: status, stats, DriverError text, the calls the robot received.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from ferhal.drivers.pepper_leds import client
from ferhal.drivers.pepper_leds.client import FAULT, OFFLINE, ONLINE, PepperLeds
from ferhal.drivers.pepper_leds.core import LedConfig
from ferhal.errors import DriverError

from .conftest import wait_until

URL = "tcp://127.0.0.1:9559"
GROUPS = ["AllLeds", "ChestLeds", "EarLeds", "FaceLeds", "LeftFaceLeds", "RightFaceLeds"]


class Future:
    """A qi.Future that is finished at once (value or error), or never (``pending=True``)."""

    def __init__(self, value: Any = None, error: str | None = None, pending: bool = False) -> None:
        self._value, self._error, self._pending = value, error, pending
        self.cancelled = False

    def wait(self, ms: int) -> None:
        if self._pending:
            time.sleep(min(ms, 50) / 1000.0)

    def isFinished(self) -> bool:  # noqa: N802 (libqi's names)
        return not self._pending

    def hasError(self) -> bool:  # noqa: N802
        return self._error is not None

    def error(self) -> str:
        return str(self._error)

    def value(self) -> Any:
        return self._value

    def cancel(self) -> None:
        self.cancelled = True
        raise RuntimeError("cancel is not supported")

    def addCallback(self, fn: Callable[[Any], None]) -> None:  # noqa: N802
        fn(self)


class Signal:
    def __init__(self, fail_disconnect: bool = False) -> None:
        self.callbacks: dict[int, Callable[[str], None]] = {}
        self.fail_disconnect = fail_disconnect

    def connect(self, fn: Callable[[str], None]) -> int:
        self.callbacks[len(self.callbacks) + 1] = fn
        return len(self.callbacks)

    def disconnect(self, link: int) -> None:
        if self.fail_disconnect:
            raise RuntimeError("signal already gone")
        self.callbacks.pop(link, None)


class Robot:
    """What every session of the stand-in sees: the calls received, and how the next ones answer."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...]]] = []
        self.answer: Callable[[str, tuple[Any, ...]], Future] = lambda m, a: Future()
        self.connected = True
        self.connect_future: Callable[[], Future] = Future
        self.groups: Any = GROUPS
        self.close_raises = False
        self.sessions: list[Session] = []
        self.lock = threading.Lock()


class Leds:
    def __init__(self, robot: Robot) -> None:
        self._robot = robot

    def listGroups(self, _async: bool = False) -> Future:  # noqa: N802
        return Future(self._robot.groups)

    def __getattr__(self, method: str) -> Callable[..., Future]:
        def call(*args: Any, _async: bool = False) -> Future:
            with self._robot.lock:
                self._robot.calls.append((method, args))
            return self._robot.answer(method, args)

        return call


class Session:
    def __init__(self, robot: Robot) -> None:
        self._robot = robot
        self.disconnected = Signal(fail_disconnect=robot.close_raises)
        self.closed = False
        robot.sessions.append(self)

    def connect(self, url: str, _async: bool = False) -> Future:
        return self._robot.connect_future()

    def service(self, name: str, _async: bool = False) -> Future:
        return Future(Leds(self._robot))

    def isConnected(self) -> bool:  # noqa: N802
        return self._robot.connected and not self.closed

    def close(self) -> None:
        self.closed = True
        if self._robot.close_raises:
            raise RuntimeError("session already closed")


class FakeQi:
    def __init__(self, robot: Robot) -> None:
        self._robot = robot

    def Session(self) -> Session:  # noqa: N802
        return Session(self._robot)


@pytest.fixture
def robot(monkeypatch: pytest.MonkeyPatch) -> Robot:
    r = Robot()
    monkeypatch.setattr(client, "import_qi", lambda: FakeQi(r))
    return r


@pytest.fixture
def open_driver(robot: Robot) -> Iterator[Callable[..., PepperLeds]]:
    opened: list[PepperLeds] = []

    def _open(**kwargs: Any) -> PepperLeds:
        kwargs.setdefault("timeout", 0.2)
        kwargs.setdefault("backoff", (0.02, 0.05))
        d = PepperLeds(URL, LedConfig(fade=0.0), **kwargs)
        opened.append(d)
        return d

    yield _open
    for d in opened:
        d.close()


def fades(robot: Robot) -> list[tuple[Any, ...]]:
    with robot.lock:
        return [a for m, a in robot.calls if m == "fadeRGB"]


def test_nothing_shown_yet_is_none(open_driver) -> None:
    d = open_driver()
    assert d.last_shown() is None and d.desired is None
    d.show("happy")
    assert d.last_shown().colours == {"FaceLeds": 0x00FF00, "ChestLeds": 0x00FF00}


def test_a_call_refused_by_a_connected_robot_is_counted_and_sent_again_next_time(robot: Robot, open_driver) -> None:
    d = open_driver()
    robot.answer = lambda m, a: Future(error="ALLeds::fadeRGB: refused\nTraceback (most recent call last):\n  x")
    d.show("sad")
    assert d.stats["call_errors"] == 2 and d.pending == 0
    assert d.status[0] == ONLINE  # the robot is there; it refused
    robot.answer = lambda m, a: Future()
    d.show("sad")  # the same colour again: it was not shown, so it is sent again
    assert fades(robot) == [("FaceLeds", 0x0000FF, 0.0), ("ChestLeds", 0x0000FF, 0.0)] * 2
    assert d.stats["call_errors"] == 2


def test_a_call_that_fails_with_the_session_reconnects_and_restores(robot: Robot, open_driver) -> None:
    d = open_driver()

    def lost(method: str, args: tuple[Any, ...]) -> Future:
        robot.connected = False
        return Future(error="session closed")

    robot.answer = lost
    d.show("anger")
    assert d.status[0] == FAULT
    assert d.status[1] == "lost tcp://127.0.0.1:9559: session closed; retrying every 0.05 s"
    assert d.stats["disconnects"] == 1  # the second call's failure finds the link already dead
    robot.answer = lambda m, a: Future()
    robot.connected = True
    assert wait_until(lambda: d.status == (ONLINE, "reconnected to tcp://127.0.0.1:9559"))
    assert wait_until(lambda: fades(robot)[-2:] == [("FaceLeds", 0xFF0000, 0.0), ("ChestLeds", 0xFF0000, 0.0)])
    assert d.stats["reconnects"] == 1
    assert robot.sessions[0].closed  # the dead session was closed


def test_a_proxy_that_raises_is_a_call_error_and_isconnected_failing_means_lost(robot: Robot, open_driver) -> None:
    d = open_driver()

    def raising(method: str, args: tuple[Any, ...]) -> Future:
        raise RuntimeError("proxy is dead")

    robot.answer = raising
    robot.sessions[0].isConnected = lambda: (_ for _ in ()).throw(RuntimeError("no session"))  # type: ignore[method-assign]
    d.show("fear")
    assert d.status[0] == FAULT and "proxy is dead" in d.status[1]
    assert d.stats["call_errors"] == 1 and d.pending == 0
    robot.answer = lambda m, a: Future()
    assert wait_until(lambda: d.status[0] == ONLINE)
    assert wait_until(lambda: ("ChestLeds", 0xFFFF00, 0.0) in fades(robot))


def test_a_session_gone_while_connecting_fails_the_open(robot: Robot) -> None:
    robot.connected = False
    with pytest.raises(DriverError) as err:
        PepperLeds(URL, LedConfig(fade=0.0), timeout=0.2)
    assert str(err.value) == "cannot connect to NAOqi at tcp://127.0.0.1:9559: disconnected while connecting"
    assert robot.sessions[0].closed


def test_a_session_gone_while_reconnecting_is_retried(robot: Robot, open_driver) -> None:
    d = open_driver()
    d.show("happy")
    robot.connected = False
    robot.sessions[0].disconnected.callbacks[1]("socket closed")  # libqi's disconnected signal
    assert d.status[0] == FAULT and "socket closed" in d.status[1]
    assert wait_until(lambda: d.stats["connect_failures"] >= 2)  # sessions that drop at once: retried
    assert d.status[0] == FAULT  # never "reconnected" on a session that is already gone
    robot.connected = True
    assert wait_until(lambda: d.status[0] == ONLINE)
    assert wait_until(lambda: fades(robot)[-1] == ("ChestLeds", 0x00FF00, 0.0))


def test_close_survives_a_session_that_complains(robot: Robot) -> None:
    robot.close_raises = True
    d = PepperLeds(URL, LedConfig(fade=0.0), timeout=0.2, backoff=(0.02, 0.05))
    d.close()
    assert d.status == (OFFLINE, "closed")
    assert robot.sessions[0].closed
    with pytest.raises(DriverError, match=r"^pepper driver for tcp://127.0.0.1:9559 is closed$"):
        d.show("happy")


def test_a_connect_that_never_answers_times_out(robot: Robot) -> None:
    robot.close_raises = True  # and the session refuses to close: the timeout is still what is said
    pending = Future(pending=True)
    robot.connect_future = lambda: pending
    with pytest.raises(DriverError) as err:
        PepperLeds(URL, LedConfig(fade=0.0), timeout=0.2)
    assert str(err.value) == (
        "cannot connect to NAOqi at tcp://127.0.0.1:9559: no answer from tcp://127.0.0.1:9559 within 0.2 s"
    )
    assert pending.cancelled


def test_a_silent_tcp_peer_times_out_with_real_libqi() -> None:
    with socket.socket() as srv:  # accepts the connection and never says a word, as a hung robot
        srv.bind(("127.0.0.1", 0))
        srv.listen(4)
        url = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
        t0 = time.monotonic()
        with pytest.raises(DriverError) as err:
            PepperLeds(url, LedConfig(), timeout=0.5)
        assert time.monotonic() - t0 < 10.0
    assert str(err.value) == f"cannot connect to NAOqi at {url}: no answer from {url} within 0.5 s"
