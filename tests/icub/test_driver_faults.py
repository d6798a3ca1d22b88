"""The iCub driver on a scripted serial port: short writes, drain, failing close, refresh, close mid-reconnect.

The port here is a small stand-in for a pyserial port whose faults the test chooses (a real pty
cannot be told to write half a command); what it records is what a board on the wire would see.
"""

from __future__ import annotations

import threading
import time

import pytest
import serial

from ferhal import ConfigError
from ferhal.drivers.icub_face_serial import FAULT, OFFLINE, ONLINE, Backoff, IcubFaceDriver, open_icub_face
from ferhal.drivers.icub_face_serial.line import LineSettings

#: docs/HARDWARE.md §2, happy and sad with the default emotion table
HAPPY = ["L02", "R02", "M0B", "S70"]
SAD = ["L02", "R02", "M38"]


class ScriptedPort:
    """A serial port: records each write; ``short``, ``broken`` and the ``fail_*`` flags make it misbehave."""

    def __init__(self, short: bool = False, broken: bool = False, fail_close: bool = False,
                 fail_cancel: bool = False, rx: bytes = b"") -> None:
        self.writes: list[bytes] = []
        self.flushes = 0
        self.short, self.broken = short, broken
        self.fail_close, self.fail_cancel = fail_close, fail_cancel
        self.rx = bytearray(rx)
        self.closed = False
        self._lock = threading.Lock()

    @property
    def commands(self) -> list[str]:
        with self._lock:
            return [w.decode() for w in self.writes]

    def write(self, data: bytes) -> int:
        if self.broken:
            raise serial.SerialException("device reports readiness to read but returned no data")
        with self._lock:
            self.writes.append(bytes(data))
        return len(data) - 1 if self.short else len(data)

    def flush(self) -> None:
        self.flushes += 1

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def read(self, n: int) -> bytes:
        if self.closed:
            raise serial.SerialException("port closed")
        with self._lock:
            if self.rx:
                out, self.rx[:] = bytes(self.rx[:n]), self.rx[n:]
                return out
        time.sleep(0.02)  # the read timeout of a quiet line
        return b""

    def cancel_read(self) -> None:
        if self.fail_cancel:
            raise OSError("cancel not supported")

    def close(self) -> None:
        self.closed = True
        if self.fail_close:
            raise OSError("close failed")


def _driver(ports: list[ScriptedPort], opened: list[ScriptedPort] | None = None, **kw) -> IcubFaceDriver:
    """A driver whose opener hands out ``ports`` in turn (then refuses, as a missing device does)."""
    opened = opened if opened is not None else []

    def opener(url: str, line: LineSettings) -> ScriptedPort:
        if not ports:
            from ferhal.errors import DriverError
            raise DriverError(f"serial port {url}: no such device")
        port = ports.pop(0)
        opened.append(port)
        return port

    kw.setdefault("backoff", Backoff(initial=0.02, maximum=0.1))
    kw.setdefault("line", LineSettings(gap=0, poll=0.05))
    return IcubFaceDriver("scripted://face", opener=opener, **kw)


def test_a_short_write_is_a_lost_port_and_the_next_port_gets_the_whole_face(wait_until) -> None:
    bad, good = ScriptedPort(short=True), ScriptedPort()
    drv = _driver([bad, good])
    try:
        drv.show("happy")
        assert wait_until(lambda: good.commands == HAPPY)  # restored on the next port
        assert bad.commands == ["L02"]  # the first command came out short: nothing more was sent there
        assert bad.closed
        assert drv.stats["losses"] == 1 and drv.stats["reconnects"] == 1
        assert drv.status == (ONLINE, "serial port scripted://face open (9600 7E1)")
    finally:
        drv.close()


def test_a_short_write_with_no_port_to_come_back_gives_up(wait_until) -> None:
    drv = _driver([ScriptedPort(short=True)], backoff=Backoff(initial=0.02, maximum=0.1, attempts=1))
    try:
        drv.show("sad")
        assert wait_until(lambda: "gave up" in drv.status[1])
        assert drv.status == (FAULT, "serial port scripted://face lost; gave up after 1 reconnect attempts")
    finally:
        drv.close()


def test_fault_detail_while_retrying() -> None:
    ready = threading.Event()

    def opener(url: str, line: LineSettings) -> ScriptedPort:
        if not ready.is_set():
            ready.set()
            return ScriptedPort(short=True)
        from ferhal.errors import DriverError
        raise DriverError("gone")

    drv = IcubFaceDriver("scripted://face", opener=opener, line=LineSettings(gap=0, poll=0.05),
                         backoff=Backoff(initial=0.05, maximum=0.5))
    try:
        drv.show("sad")
        assert drv.status == (FAULT, "serial port scripted://face lost (write failed: short write (2 of 3 bytes)); "
                                     "retrying every 0.5 s")
    finally:
        drv.close()


def test_drain_flushes_after_every_command() -> None:
    port = ScriptedPort()
    drv = _driver([port], line=LineSettings(gap=0, poll=0.05, drain=True))
    try:
        drv.show("happy")
        assert port.commands == HAPPY and port.flushes == 4
        drv.show("sad")  # only the mouth changes ... and the eyelids stay
        assert port.commands == HAPPY + ["M38"] and port.flushes == 5
    finally:
        drv.close()


def test_commands_for_is_the_whole_face_without_io() -> None:
    port = ScriptedPort()
    drv = _driver([port])
    try:
        assert [c.text for c in drv.commands_for("happy")] == HAPPY
        assert [c.text for c in drv.commands_for("sad")] == SAD  # sad on L, R, M: eyelids untouched
        assert port.commands == []
    finally:
        drv.close()


def test_bytes_the_board_sends_are_counted_not_a_loss(wait_until) -> None:
    port = ScriptedPort(rx=b"\x00\x01\x02")
    drv = _driver([port])
    try:
        assert wait_until(lambda: drv.stats["rx_bytes"] == 3)
        assert drv.stats["losses"] == 0 and drv.status[0] == ONLINE
    finally:
        drv.close()


def test_a_port_that_fails_to_close_or_cancel_still_closes_the_driver() -> None:
    port = ScriptedPort(fail_close=True, fail_cancel=True)
    drv = _driver([port])
    drv.show("sad")
    drv.close()
    assert port.closed and drv.status == (OFFLINE, "serial port scripted://face closed")


def test_refresh_without_watching_rewrites_the_face_and_waits_when_nothing_is_wanted(wait_until) -> None:
    port = ScriptedPort()
    drv = _driver([port], refresh=0.1, watch=False)
    try:
        time.sleep(0.5)  # nothing shown yet: a refresh has nothing to write
        assert port.commands == [] and drv.stats["refreshes"] == 0
        drv.show("sad")
        assert wait_until(lambda: drv.stats["refreshes"] >= 2)
        got = port.commands
        assert got[:6] == SAD + SAD  # a refresh is the whole face again, in wire order
    finally:
        drv.close()


def test_a_failed_restore_is_another_loss_then_the_next_port_is_restored(wait_until) -> None:
    first, broken, last = ScriptedPort(), ScriptedPort(broken=True), ScriptedPort()
    drv = _driver([first, broken, last])
    try:
        drv.show("happy")
        assert first.commands == HAPPY
        first.close()  # the device goes away: the watcher's read fails
        assert wait_until(lambda: last.commands == HAPPY)
        assert broken.commands == [] and drv.stats["losses"] == 2 and drv.stats["reconnects"] == 2
    finally:
        drv.close()


def test_close_during_a_reconnect_releases_the_port_that_just_opened(wait_until) -> None:
    calls, release, opened = [], threading.Event(), []

    def opener(url: str, line: LineSettings) -> ScriptedPort:
        calls.append(url)
        if len(calls) > 1:
            release.wait(10)
        port = ScriptedPort(short=len(calls) == 1)
        opened.append(port)
        return port

    drv = IcubFaceDriver("scripted://face", opener=opener, line=LineSettings(gap=0, poll=0.05),
                         backoff=Backoff(initial=0.02, maximum=0.1))
    drv.show("sad")  # short write: the worker drops the port and reopens (the opener blocks)
    assert wait_until(lambda: len(calls) == 2)
    closer = threading.Thread(target=drv.close)
    closer.start()
    assert wait_until(lambda: drv._closed)  # close() has begun (it waits for the worker) before the port opens
    release.set()
    closer.join(10)
    assert not closer.is_alive()
    assert len(opened) == 2 and opened[1].closed and opened[1].commands == []
    assert drv.status == (OFFLINE, "serial port scripted://face closed")


def test_flat_options_baud_none_is_the_default_and_bad_reconnect_options_are_named() -> None:
    drv = open_icub_face(port="loop://", baud=None)
    try:
        assert drv.status == (ONLINE, "serial port loop:// open (9600 7E1)")
    finally:
        drv.close()
    with pytest.raises(ConfigError) as info:
        open_icub_face(port="loop://", reconnect_often=True)
    assert str(info.value).startswith("icub driver: bad reconnect option: ")
    assert "often" in str(info.value)


def test_an_empty_port_is_a_config_error() -> None:
    with pytest.raises(ConfigError) as info:
        IcubFaceDriver("")
    assert str(info.value) == "port = '': must be a device path or pyserial URL such as /dev/ttyACM0"
