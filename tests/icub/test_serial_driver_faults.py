"""The iCub face driver's error paths that a pty cannot provoke: short writes, read errors, a reopen that
fails, a reopen that races close(), and bad options (drivers/icub_face_serial/driver.py).

The port is a scripted stand-in for the device side: it records the bytes written and fails where told,
knowing nothing of the driver (a command is 3 ASCII bytes, no terminator: docs/HARDWARE.md §2).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import pytest
import serial

import ferhal
from ferhal.drivers.icub_face_serial.driver import Backoff, IcubFaceDriver
from ferhal.drivers.icub_face_serial.line import LineSettings
from ferhal.errors import ConfigError, DriverError
from ferhal.protocol import State

DEADLINE = 10.0
#: fast polls, no inter-command gap
LINE = LineSettings(poll=0.02, gap=0.0)


class ScriptedPort:
    """A serial port that the test scripts: how many bytes a write takes, whether a read fails."""

    def __init__(self, write_takes: int | None = None, read_error: str = "") -> None:
        self.write_takes = write_takes  # None: all of it
        self.read_error = read_error
        self.written = bytearray()
        self.closed = False
        self.lock = threading.Lock()

    @property
    def in_waiting(self) -> int:
        return 0

    def write(self, data: bytes) -> int:
        with self.lock:
            take = len(data) if self.write_takes is None else self.write_takes
            self.written += data[:take]
            return take

    def flush(self) -> None:
        pass

    def read(self, n: int) -> bytes:
        if self.read_error:
            raise serial.SerialException(self.read_error)
        time.sleep(0.01)
        return b""

    def cancel_read(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True


def _until(cond: Callable[[], object], what: str) -> None:
    end = time.monotonic() + DEADLINE
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.01)


def _opener(ports: list[object]) -> Callable[[str, LineSettings], object]:
    """Hands out ``ports`` in order; an exception in the list is raised instead (a failed reopen)."""
    calls = iter(ports)

    def open_port(url: str, line: LineSettings) -> object:
        p = next(calls)
        if isinstance(p, BaseException):
            raise p
        return p

    return open_port


def test_a_short_write_is_a_lost_port_then_the_face_is_restored() -> None:
    short, good = ScriptedPort(write_takes=1), ScriptedPort()
    d = IcubFaceDriver("fake://board", line=LINE, backoff=Backoff(initial=0.05, maximum=0.05),
                       opener=_opener([short, good]))
    try:
        d.show("happy")
        state, detail = d.status
        assert state == State.FAULT
        assert detail == ("serial port fake://board lost (write failed: short write (1 of 3 bytes)); "
                          "retrying every 0.05 s")
        assert d.stats["losses"] == 1 and d.stats["commands"] == 0
        _until(lambda: d.status[0] == State.ONLINE, "the reopened port")
        assert d.stats["reconnects"] == 1 and short.closed
        # the whole happy face is written to the new port: every part's command, 3 bytes each
        _until(lambda: len(good.written) >= 12, "the face restored")
        sent = bytes(good.written).decode("ascii")
        assert len(sent) % 3 == 0 and {sent[i] for i in range(0, len(sent), 3)} == {"L", "R", "M", "S"}, sent
    finally:
        d.close()
    assert d.status == (State.OFFLINE, "serial port fake://board closed")


def test_a_read_error_is_a_lost_port_and_failed_reopens_keep_one_status() -> None:
    broken = ScriptedPort(read_error="device reports readiness to read but returned no data")
    refused = DriverError("serial port fake://board: no such device")
    d = IcubFaceDriver("fake://board", line=LINE, backoff=Backoff(initial=0.02, maximum=0.02, attempts=3),
                       opener=_opener([broken, refused, refused, refused]))
    try:
        _until(lambda: d.stats["losses"] == 1, "the read error")
        lost = ("serial port fake://board lost (read failed: device reports readiness to read but returned no "
                "data); retrying every 0.02 s")
        assert d.status == (State.FAULT, lost)
        _until(lambda: d.stats["reconnect_attempts"] == 4, "three failed reopens and the one that gives up")
        assert d.status == (State.FAULT, "serial port fake://board lost; gave up after 3 reconnect attempts")
        assert d.stats["reconnects"] == 0 and broken.closed
        d.show("sad")  # remembered, not written: there is no port
        assert d.stats["commands"] == 0
    finally:
        d.close()


def test_a_reopen_that_ends_after_close_closes_the_new_port() -> None:
    first = ScriptedPort(read_error="gone")
    late = ScriptedPort()
    entered, release = threading.Event(), threading.Event()

    def opener(url: str, line: LineSettings) -> object:
        if not entered.is_set() and opener.calls:  # type: ignore[attr-defined]
            entered.set()
            release.wait(DEADLINE)
            return late
        opener.calls += 1  # type: ignore[attr-defined]
        return first

    opener.calls = 0  # type: ignore[attr-defined]
    d = IcubFaceDriver("fake://board", line=LINE, backoff=Backoff(initial=0.01, maximum=0.01), opener=opener)
    assert entered.wait(DEADLINE), "the driver never tried to reopen"
    closer = threading.Thread(target=d.close)
    closer.start()
    _until(lambda: _refuses_shows(d), "close() to mark the driver closed")
    release.set()  # the reopen succeeds only now, after close()
    closer.join(DEADLINE)
    assert not closer.is_alive()
    _until(lambda: late.closed, "the late port closed")
    assert d.stats["reconnects"] == 0 and late.written == b""
    with pytest.raises(DriverError, match=r"^serial port fake://board: driver is closed$"):
        d.show("happy")


def _refuses_shows(d: IcubFaceDriver) -> bool:
    try:
        d.show("neutral")
    except DriverError:
        return True
    return False


@pytest.mark.parametrize("port", [None, 5, b"/dev/ttyACM0"])
def test_a_port_that_is_no_path_is_a_config_error(port: object) -> None:
    with pytest.raises(ConfigError) as err:
        IcubFaceDriver(port, opener=_opener([]))  # type: ignore[arg-type]
    assert str(err.value) == f"port = {port!r}: must be a device path or pyserial URL such as /dev/ttyACM0"


def test_an_unknown_reconnect_option_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match=r"^icub driver: bad reconnect option: .*'often'"):
        ferhal.open_driver("icub", port="loop://", reconnect_often=True)
