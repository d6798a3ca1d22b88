"""The generic driver node: run_driver_node with a test driver on a real broker, and ferhal-drive's main."""

from __future__ import annotations

import argparse
import os
import signal
import threading
from typing import Any, ClassVar

import pytest

import ferhal
from ferhal import Expression
from ferhal.drive import run_driver_node
from ferhal.drivers import Driver, DriverPlugin
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, State, StatusMessage


class RecordingDriver(Driver):
    """A driver that remembers what it was asked to show; it fails on request, like a lost device."""

    def __init__(self, fail_on: Expression | None = None) -> None:
        self.shown: list[Expression] = []
        self.fail_on = fail_on
        self.state: tuple[int, str] = (1, "ready")
        self.closed = False
        self.lock = threading.Lock()

    def show(self, expression: Expression | str | int) -> None:
        expression = Expression.parse(expression)
        if expression == self.fail_on:
            raise ferhal.DriverError(f"cannot show {expression.name.lower()}")
        with self.lock:
            self.shown.append(expression)

    def close(self) -> None:
        self.closed = True

    @property
    def status(self) -> tuple[int, str]:
        return self.state


def expr(category: Expression, seq: int = 0) -> ExpressionMessage:
    return ExpressionMessage(category=category, source="esr9", seq=seq)


@pytest.fixture
def node(broker, closing):
    """A running node loop on ferhal/expressions/test; yields (driver, bus, publisher, watcher stream)."""
    driver = RecordingDriver(fail_on=Expression.FEAR)
    watcher = closing(ferhal.connect(broker.url))
    statuses = watcher.messages("ferhal/status/test-driver", timeout=10)
    bus = closing(ferhal.connect(broker.url, node="test-driver"))
    stop = threading.Event()
    result: dict[str, Any] = {}

    def run() -> None:
        result["stats"] = run_driver_node(driver, bus, "ferhal/expressions/test", stop, poll=0.05)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    pub = closing(ferhal.connect(broker.url))
    first = next(statuses)[1]  # published once the node is subscribed
    assert (first.state, first.detail) == (State.ONLINE, "ready")
    yield driver, bus, pub, statuses, stop, thread, result
    stop.set()
    thread.join(timeout=10)


def test_node_shows_expressions_and_skips_the_rest(node, wait_for) -> None:
    driver, bus, pub, statuses, stop, thread, result = node
    topic = "ferhal/expressions/test"
    pub.publish(topic, expr(Expression.HAPPY, 0), qos=1)
    pub.publish(topic, FrameMessage(width=1, height=1, encoding=Encoding.MONO8, data=b"\x00"), qos=1)
    pub.publish(topic, b"\xffgarbage", qos=1)
    pub.publish(topic, StatusMessage(state=State.ONLINE), qos=1)
    pub.publish(topic, expr(Expression.FEAR, 1), qos=1)  # the driver raises on this one
    pub.publish(topic, expr(Expression.SAD, 2), qos=1)
    pub.publish(topic, expr(Expression.CONTEMPT, 3), qos=1)
    wait_for(lambda: len(driver.shown) == 3, what="three expressions shown")
    assert driver.shown == [Expression.HAPPY, Expression.SAD, Expression.CONTEMPT]
    assert bus.stats.undecodable == 1
    stop.set()
    thread.join(timeout=10)
    assert not thread.is_alive()
    stats = result["stats"]
    assert (stats.shown, stats.skipped, stats.errors) == (3, 2, 1)


def test_node_publishes_status_changes(node, wait_for) -> None:
    driver, bus, pub, statuses, stop, thread, result = node
    driver.state = (2, "serial port /dev/ttyUSB0 lost")
    msg = next(statuses)[1]
    assert (msg.state, msg.source) == (State.FAULT, "test-driver")
    assert msg.detail == "serial port /dev/ttyUSB0 lost"
    driver.state = (1, "reopened")
    msg = next(statuses)[1]
    assert (msg.state, msg.detail) == (State.ONLINE, "reopened")
    # no change, no message: the next status out is the next change (a positive control), not a repeat
    driver.state = (2, "serial port /dev/ttyUSB0 lost again")
    msg = next(statuses)[1]
    assert (msg.state, msg.detail) == (State.FAULT, "serial port /dev/ttyUSB0 lost again")
    stop.set()
    thread.join(timeout=10)
    assert result["stats"].status_changes == 4


class BrokenStatusDriver(RecordingDriver):
    @property
    def status(self) -> tuple[int, str]:
        raise OSError("device vanished")


def test_a_failing_status_is_a_fault(broker, closing) -> None:
    watcher = closing(ferhal.connect(broker.url))
    statuses = watcher.messages("ferhal/status/broken", timeout=10)
    bus = closing(ferhal.connect(broker.url, node="broken"))
    stop = threading.Event()
    stop.set()  # one status report, then out
    stats = run_driver_node(BrokenStatusDriver(), bus, "x", stop)
    msg = next(statuses)[1]
    assert msg.state == State.FAULT and "device vanished" in msg.detail
    assert stats.status_changes == 1


class RecordingPlugin(DriverPlugin):
    """A test-only plugin handed to ferhal-drive's main in place of an entry-point lookup."""

    name: ClassVar[str] = "recording"
    default_topic: ClassVar[str] = "ferhal/expressions/recording"
    summary: ClassVar[str] = "test driver"
    opened: ClassVar[list[RecordingDriver]] = []

    @classmethod
    def open(cls, **kwargs: Any) -> Driver:
        driver = RecordingDriver(**kwargs)
        cls.opened.append(driver)
        return driver

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--fail-on", type=Expression.from_name, default=None)

    @classmethod
    def open_from_args(cls, args: argparse.Namespace) -> Driver:
        if args.fail_on == Expression.NEUTRAL:
            raise ferhal.DriverError("no such device /dev/ttyFAKE")
        if args.fail_on == Expression.DISGUST:
            raise ferhal.ConfigError("bad option")
        return cls.open(fail_on=args.fail_on)


def test_drive_main_runs_until_sigint(broker, closing, monkeypatch, wait_for) -> None:
    import ferhal.drive as drive

    monkeypatch.setattr(drive, "load_plugin", lambda name: RecordingPlugin)
    RecordingPlugin.opened.clear()
    watcher = closing(ferhal.connect(broker.url))
    statuses = watcher.messages("ferhal/status/recording-driver", timeout=15)

    def feed() -> None:
        try:
            with ferhal.connect(broker.url) as pub:
                assert next(statuses)[1].state == State.ONLINE  # the node loop is subscribed
                pub.publish("ferhal/expressions/recording", expr(Expression.ANGER), qos=1)
                wait_for(lambda: RecordingPlugin.opened and RecordingPlugin.opened[0].shown, what="anger")
        finally:  # always stop main(), or the test would hang
            os.kill(os.getpid(), signal.SIGINT)

    t = threading.Thread(target=feed, daemon=True)
    t.start()
    rc = drive.main(["--heartbeat", "3", "--wait", "recording", "--broker", broker.url, "--fail-on", "fear", "-q"])
    t.join(timeout=10)
    assert rc == 0
    driver = RecordingPlugin.opened[0]
    assert driver.shown[0] == Expression.ANGER and driver.fail_on == Expression.FEAR
    assert driver.closed
    assert next(statuses)[1].state == State.OFFLINE  # close() said goodbye


def test_drive_main_cannot_start(broker, monkeypatch, dead_port, capsys) -> None:
    import ferhal.drive as drive

    # each main() gets its own node name (its MQTT client id): a broker takes over a session whose id is reused
    # (MQTT 3.1.1 §3.1.4), so a lingering connection of an earlier call could cut a later one off
    assert drive.main(["no-such-driver", "--broker", broker.url, "--node", "cannot-start-1"]) == 2  # usage: exit 2
    assert "unknown driver 'no-such-driver'" in capsys.readouterr().err
    monkeypatch.setattr(drive, "load_plugin", lambda name: RecordingPlugin)
    assert drive.main(["recording", "--broker", f"mqtt://127.0.0.1:{dead_port()}", "--node", "cannot-start-2"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("ferhal-drive: cannot reach broker") and "`ferhal-broker`" in err
    assert drive.main(["recording", "--broker", broker.url, "--fail-on", "neutral", "--node", "cannot-start-3"]) == 1
    assert "cannot open driver 'recording': no such device /dev/ttyFAKE" in capsys.readouterr().err
    assert drive.main(["recording", "--broker", broker.url, "--fail-on", "disgust", "--wait",
                       "--node", "cannot-start-5"]) == 2
    assert "cannot open driver 'recording': bad option" in capsys.readouterr().err
    assert drive.main(["recording", "--broker", broker.url, "--node", "Bad Node"]) == 2
    assert "node 'Bad Node'" in capsys.readouterr().err

    def broken_entry_point(name: str) -> type[DriverPlugin]:
        raise AttributeError("module 'x' has no attribute 'Plugin'")

    monkeypatch.setattr(drive, "load_plugin", broken_entry_point)
    assert drive.main(["broken", "--broker", broker.url, "--node", "cannot-start-4"]) == 1
    assert "driver 'broken' cannot be loaded: AttributeError" in capsys.readouterr().err


def test_the_driver_name_is_found_after_wait_and_heartbeat() -> None:
    import ferhal.drive as drive

    pre, _ = drive._pre_parser().parse_known_args(["--heartbeat", "3", "--wait", "icub", "--port", "loop://"])
    assert pre.name == "icub"
