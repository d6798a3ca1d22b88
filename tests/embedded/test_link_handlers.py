"""ferhal-link's handlers that keep it running when one side fails (ferhal/link.py): a device that refuses a
send or the restored face, a status callback or a bus publish that raises, a device that cannot be opened.

The device is a scripted stand-in (no serial port): it fails where the test says, knowing nothing of the link.
"""

from __future__ import annotations

import logging
import threading
import time

import pytest

from ferhal import DriverError
from ferhal.bus import BusError
from ferhal.link import LinkBridge, LinkRunner
from ferhal.protocol import Expression, ExpressionMessage, State, StatusMessage

DEADLINE = 10.0


def expr(category: Expression = Expression.HAPPY) -> ExpressionMessage:
    return ExpressionMessage(source="esr9", seq=1, stamp=1, category=category)


class ScriptedDevice:
    """A device whose sends fail while ``refuse`` is set, and whose reads hand out ``incoming`` once."""

    where = "scripted:0"

    def __init__(self, refuse: str = "", incoming: list[object] | None = None, read_error: str = "") -> None:
        self.refuse = refuse
        self.sent: list[object] = []
        self.incoming = list(incoming or [])
        self.read_error = read_error
        self.dropped = 0
        self.closed = False

    def send(self, msg: object) -> None:
        if self.refuse:
            raise DriverError(self.refuse)
        self.sent.append(msg)

    def recv(self, timeout: float) -> list[object]:
        if self.incoming:
            out, self.incoming = self.incoming, []
            return out
        if self.read_error:
            raise DriverError(self.read_error)
        time.sleep(min(timeout, 0.01))
        return []

    def close(self) -> None:
        self.closed = True


def _until(cond, what: str) -> None:
    end = time.monotonic() + DEADLINE
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.01)


def test_a_refused_send_is_counted_and_logged_ten_times_then_every_thousandth(caplog) -> None:
    caplog.set_level(logging.WARNING, logger="ferhal.link")
    bridge = LinkBridge("board", lambda *a: None)
    device = ScriptedDevice(refuse="write to scripted:0 failed: EIO")
    bridge.attach(device)
    for _ in range(1000):
        assert bridge.deliver(expr()) is False
    assert bridge.counts["down_failed"] == 1000 and bridge.counts["down"] == 0
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("sending to")]
    assert lines[0] == "sending to scripted:0 failed: write to scripted:0 failed: EIO [1 so far]"
    assert [ln.rsplit("[", 1)[1] for ln in lines] == [f"{n} so far]" for n in (*range(1, 11), 1000)]
    device.refuse = ""
    assert bridge.deliver(expr(Expression.SAD)) is True  # positive control: the same device, now taking it
    assert bridge.counts["down"] == 1 and device.sent[-1].category == Expression.SAD


def test_a_message_without_a_device_is_dropped_and_the_face_is_restored_on_attach() -> None:
    bridge = LinkBridge("board", lambda *a: None)
    assert bridge.deliver(expr(Expression.ANGER)) is False
    assert bridge.counts["down_dropped"] == 1
    device = ScriptedDevice()
    bridge.attach(device)
    assert [m.category for m in device.sent] == [Expression.ANGER] and bridge.counts["restored"] == 1


def test_a_restore_that_fails_is_logged_and_counted(caplog) -> None:
    caplog.set_level(logging.WARNING, logger="ferhal.link")
    bridge = LinkBridge("board", lambda *a: None)
    bridge.deliver(expr(Expression.FEAR))  # remembered: no device yet
    bridge.attach(ScriptedDevice(refuse="board is booting"))
    assert bridge.counts["restored"] == 0 and bridge.counts["down_failed"] == 1
    assert "restoring the face on scripted:0 failed: board is booting" in [r.getMessage() for r in caplog.records]


def _runner(device_or_error, **kw) -> tuple[LinkRunner, LinkBridge, threading.Event, list]:
    published: list[tuple[str, object]] = []
    bridge = LinkBridge("board", lambda topic, msg, retain: published.append((topic, msg)))
    stop = threading.Event()

    def open_device():
        if isinstance(device_or_error, BaseException):
            raise device_or_error
        return device_or_error

    runner = LinkRunner(bridge, open_device, stop, backoff_min=0.01, backoff_max=0.05, poll=0.01, **kw)
    return runner, bridge, stop, published


def test_a_status_callback_that_raises_is_logged_and_the_link_carries_on(caplog) -> None:
    caplog.set_level(logging.ERROR, logger="ferhal.link")
    device = ScriptedDevice(incoming=[StatusMessage(state=State.ONLINE, source="led1", seq=7, stamp=9)])

    def on_state(state: int, what: str) -> None:
        raise BusError("bus to mqtt://127.0.0.1:1 is closed")

    runner, bridge, stop, published = _runner(device, on_state=on_state)
    t = threading.Thread(target=runner.run, daemon=True)
    t.start()
    try:
        _until(lambda: bridge.counts["status_up"] == 1, "the device's status relayed")
    finally:
        stop.set()
        t.join(DEADLINE)
    assert not t.is_alive()
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert errors and errors[0].startswith("cannot report link state (1, 'connected to scripted:0; bad frames 0; "
                                           "dropped 0 for the device'): bus to mqtt://127.0.0.1:1 is closed"), errors
    topic, msg = published[0]
    assert topic == "ferhal/status/board" and msg.detail == " (from led1 seq 7 stamp 9)"


def test_a_publish_that_fails_is_logged_and_the_next_message_still_goes(caplog) -> None:
    caplog.set_level(logging.ERROR, logger="ferhal.link")
    first, second = expr(Expression.SAD), expr(Expression.HAPPY)
    device = ScriptedDevice(incoming=[first, second])
    sent: list[object] = []

    def publish(topic: str, msg: object, retain: bool) -> None:
        if msg is first:
            raise BusError("payload refused")
        sent.append(msg)

    bridge = LinkBridge("board", publish)
    stop = threading.Event()
    runner = LinkRunner(bridge, lambda: device, stop, poll=0.01)
    t = threading.Thread(target=runner.run, daemon=True)
    t.start()
    try:
        _until(lambda: sent, "the second message")
    finally:
        stop.set()
        t.join(DEADLINE)
    assert sent == [second]
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert errors == ["cannot publish a ExpressionMessage from the device: payload refused"], errors


def test_a_lost_device_is_reported_once_however_often_the_reopen_fails(caplog) -> None:
    caplog.set_level(logging.WARNING, logger="ferhal.link")
    device = ScriptedDevice(read_error="read from scripted:0 failed: EIO")
    tries: list[int] = []
    states: list[tuple[int, str]] = []
    bridge = LinkBridge("board", lambda *a: None)
    stop = threading.Event()

    def open_device():
        tries.append(1)
        if len(tries) == 1:
            return device
        raise DriverError("cannot open serial port 'scripted:0': gone")

    runner = LinkRunner(bridge, open_device, stop, backoff_min=0.01, backoff_max=0.02, poll=0.01,
                        on_state=lambda s, w: states.append((s, w)))
    t = threading.Thread(target=runner.run, daemon=True)
    t.start()
    try:
        _until(lambda: len(tries) >= 6, "five failed reopens")
    finally:
        stop.set()
        t.join(DEADLINE)
    assert device.closed
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["device board lost on scripted:0: read from scripted:0 failed: EIO"], msgs
    assert [s for s, _ in states] == [State.ONLINE, State.FAULT], states
    assert states[1][1] == "device lost: read from scripted:0 failed: EIO; bad frames 0; dropped 0 for the device"


def test_waiting_for_a_device_at_start_is_reported_once(caplog) -> None:
    caplog.set_level(logging.WARNING, logger="ferhal.link")
    tries: list[int] = []
    states: list[tuple[int, str]] = []
    stop = threading.Event()

    def open_device():
        tries.append(1)
        raise DriverError("cannot open serial port 'scripted:0': gone")

    runner = LinkRunner(LinkBridge("board", lambda *a: None), open_device, stop, backoff_min=0.01,
                        backoff_max=0.02, poll=0.01, wait=True, on_state=lambda s, w: states.append((s, w)))
    t = threading.Thread(target=runner.run, daemon=True)
    t.start()
    try:
        _until(lambda: len(tries) >= 4, "three more tries")
    finally:
        stop.set()
        t.join(DEADLINE)
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["waiting for the device (--wait) board: cannot open serial port 'scripted:0': gone; retrying, "
                    "at most 0.02 s apart"], msgs
    assert states == [(State.FAULT, "waiting for the device (--wait): cannot open serial port 'scripted:0': gone; "
                                    "bad frames 0; dropped 0 for the device")]


def test_no_device_at_start_without_wait_is_raised() -> None:
    runner, _bridge, _stop, _published = _runner(DriverError("cannot open serial port '/dev/ttyX': gone"),
                                                 wait=False)
    with pytest.raises(DriverError, match=r"^cannot open serial port '/dev/ttyX': gone$"):
        runner.run()
