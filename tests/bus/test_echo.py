"""ferhal-echo as a user runs it: a subprocess printing what arrives on the bus."""

from __future__ import annotations

import json
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import ferhal
from ferhal import Expression
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, State, StatusMessage

EXPR = ExpressionMessage(category=Expression.HAPPY, source="esr9", seq=7, stamp=1_700_000_000_000_000,
                         confidence=0.875, scores=(0.0, 0.875, 0.125, 0.0, 0.0, 0.0, 0.0, 0.0))
FRAME = FrameMessage(width=4, height=2, encoding=Encoding.BGR8, data=bytes(range(65, 89)), source="cam0",
                     seq=3, stamp=1_700_000_000_500_000)
STATUS = StatusMessage(state=State.FAULT, detail="port lost", source="icub-driver", seq=1, stamp=5)


class Echo:
    """ferhal-echo in a subprocess, its stdout and stderr read line by line with deadlines."""

    def __init__(self, *args: str, script: bool = False) -> None:
        exe = Path(sys.executable).with_name("ferhal-echo")
        cmd = [str(exe)] if script and exe.exists() else [sys.executable, "-m", "ferhal.echo"]
        self.proc = subprocess.Popen(
            [*cmd, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
        )
        self.out: queue.Queue[str] = queue.Queue()
        self.err: queue.Queue[str] = queue.Queue()
        for stream, q in ((self.proc.stdout, self.out), (self.proc.stderr, self.err)):
            threading.Thread(target=self._pump, args=(stream, q), daemon=True).start()

    @staticmethod
    def _pump(stream, q: queue.Queue[str]) -> None:
        for line in stream:
            q.put(line.rstrip("\n"))
        stream.close()

    def line(self, q: queue.Queue[str] | None = None, timeout: float = 10.0) -> str:
        try:
            return (q or self.out).get(timeout=timeout)
        except queue.Empty:
            pytest.fail(f"no output from ferhal-echo within {timeout:g} s")

    def wait_listening(self) -> None:
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            line = self.line(self.err, timeout=max(0.1, deadline - time.monotonic()))
            if "listening on" in line:
                return
        pytest.fail("ferhal-echo never said it was listening")

    def stop(self, sig: int = signal.SIGINT) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=10)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(timeout=10)


@pytest.fixture
def echo_procs():
    procs: list[Echo] = []
    yield procs
    for e in procs:
        if e.proc.poll() is None:
            e.proc.kill()
            e.proc.wait(timeout=10)


def _publish_all(url: str) -> None:
    with ferhal.connect(url) as pub:
        pub.publish("ferhal/expressions/esr9", EXPR, qos=1)
        pub.publish("ferhal/frames/cam0", FRAME, qos=1)
        pub.publish("ferhal/status/icub-driver", STATUS, qos=1)
        pub.publish("ferhal/expressions/esr9", b"\xff\x00\x01", qos=1)


def test_echo_prints_a_compact_line_per_message(broker, echo_procs) -> None:
    e = Echo("ferhal/expressions/+", "ferhal/frames/#", "ferhal/status/+", "--broker", broker.url, "-v",
             script=True)
    echo_procs.append(e)
    e.wait_listening()
    _publish_all(broker.url)
    lines = [e.line() for _ in range(4)]
    # dates in stamps (1.7e15 us is 2023-11-14T22:13:20Z), reals rounded to 2 places
    assert lines[0].startswith("ferhal/expressions/esr9 expression esr9 #7 2023-11-14T22:13:20.000000Z ")
    assert "category=happy confidence=0.88" in lines[0]
    assert "scores=[0.00,0.88,0.12,0.00,0.00,0.00,0.00,0.00]" in lines[0]
    assert lines[1].startswith("ferhal/frames/cam0 frame cam0 #3 2023-11-14T22:13:20.500000Z ")
    assert "width=4 height=2 encoding=bgr8 data=<24 bytes>" in lines[1]
    assert "ABC" not in lines[1]  # header and size, never the pixels
    assert lines[2] == (
        'ferhal/status/icub-driver status icub-driver #1 1970-01-01T00:00:00.000005Z state=fault detail="port lost"'
    )
    assert lines[3].startswith("ferhal/expressions/esr9 undecodable (3 bytes): ")
    assert e.proc.poll() is None  # a bad payload is a line, not the end
    assert e.stop(signal.SIGINT) == 0


def test_echo_json(broker, echo_procs) -> None:
    e = Echo("ferhal/#", "--broker", broker.url, "--json", "-v")
    echo_procs.append(e)
    e.wait_listening()
    _publish_all(broker.url)
    rows = [json.loads(e.line()) for _ in range(4)]
    assert rows[0] == {
        "topic": "ferhal/expressions/esr9", "retained": False, "kind": "expression", "source": "esr9", "seq": 7,
        "stamp": 1_700_000_000_000_000, "category": "happy", "confidence": 0.875,
        "scores": [0.0, 0.875, 0.125, 0.0, 0.0, 0.0, 0.0, 0.0],
    }
    assert rows[1] == {
        "topic": "ferhal/frames/cam0", "retained": False, "kind": "frame", "source": "cam0", "seq": 3,
        "stamp": 1_700_000_000_500_000, "width": 4, "height": 2, "encoding": "bgr8", "data_size": 24,
    }
    assert rows[2]["state"] == "fault" and rows[2]["detail"] == "port lost"
    assert rows[3]["topic"] == "ferhal/expressions/esr9" and rows[3]["size"] == 3 and rows[3]["error"]
    assert e.stop(signal.SIGTERM) == 0


def test_echo_stats(broker, echo_procs) -> None:
    e = Echo("ferhal/frames/+", "--broker", broker.url, "--stats", "--interval", "0.3", "-v")
    echo_procs.append(e)
    e.wait_listening()
    with ferhal.connect(broker.url) as pub:
        for _ in range(20):
            pub.publish("ferhal/frames/cam0", FRAME, qos=1)
        pub.publish("ferhal/frames/cam0", b"junk", qos=1)
    total = 0
    deadline = time.monotonic() + 15
    while total < 21 and time.monotonic() < deadline:
        line = e.line()
        assert line.startswith("stats ")
        if "ferhal/frames/cam0" in line:
            assert "msg/s" in line
            total += int(line.split("(")[1].split(" msgs")[0])
    assert total == 21
    assert e.stop() == 0


def test_echo_cannot_start_without_a_broker(dead_port) -> None:
    proc = subprocess.run([sys.executable, "-m", "ferhal.echo", "x", "--broker", f"mqtt://127.0.0.1:{dead_port()}"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1
    assert proc.stderr.startswith("ferhal-echo: cannot reach broker mqtt://127.0.0.1:")
    assert "ferhal-broker" in proc.stderr and "--broker" in proc.stderr  # how to get one
    assert len(proc.stderr.strip().splitlines()) == 1


def test_echo_rejects_a_bad_filter_and_url() -> None:
    for args in (["a/#/b"], ["x", "--broker", "http://h:1"]):
        proc = subprocess.run([sys.executable, "-m", "ferhal.echo", *args], capture_output=True, text=True,
                              timeout=30)
        assert proc.returncode == 2 and proc.stderr.startswith("ferhal-echo: ")  # usage errors: exit 2
        assert len(proc.stderr.strip().splitlines()) == 1


def test_echo_count_exits_by_itself(broker, echo_procs) -> None:
    e = Echo("ferhal/expressions/+", "--broker", broker.url, "--count", "2", "-v")
    echo_procs.append(e)
    e.wait_listening()
    with ferhal.connect(broker.url) as pub:
        for i in range(3):
            pub.publish("ferhal/expressions/esr9", EXPR.replace(seq=i), qos=1)
    assert [e.line().split()[3] for _ in range(2)] == ["#0", "#1"]
    assert e.proc.wait(timeout=10) == 0


def test_echo_rates_pool_topics_beyond_the_cap() -> None:
    from ferhal.echo import OTHER, Rates

    rates = Rates(max_topics=3)
    for i in range(10):
        rates.add(f"ferhal/flood/{i}", 5, ok=i % 2 == 0)
    rates.add("ferhal/flood/1", 5, ok=True)  # a topic already counted keeps its own row
    assert set(rates.count) == {"ferhal/flood/0", "ferhal/flood/1", "ferhal/flood/2", OTHER}
    assert rates.count["ferhal/flood/1"] == 2 and rates.count[OTHER] == 7
    assert sum(rates.count.values()) == 11 and rates.bad[OTHER] == 4
    lines = rates.report(time.monotonic(), as_json=False)
    assert len(lines) == 4 and any(OTHER in ln and "7 msgs" in ln for ln in lines)


@pytest.mark.parametrize("interval", ["nan", "inf", "0", "-2"])
def test_echo_refuses_an_interval_that_is_not_positive_and_finite(dead_port, interval: str) -> None:
    # nan used to pass the check and spin the --stats loop with zero timeouts, never reporting
    proc = subprocess.run([sys.executable, "-m", "ferhal.echo", "x", "--stats", "--interval", interval,
                           "--broker", f"mqtt://127.0.0.1:{dead_port()}"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"ferhal-echo: --interval {float(interval)}"), proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_echo_refuses_a_negative_count(dead_port) -> None:
    # -1 passed as "a count" and made ferhal-echo exit after the first message, as --count 1 does
    proc = subprocess.run([sys.executable, "-m", "ferhal.echo", "x", "--count", "-1",
                           "--broker", f"mqtt://127.0.0.1:{dead_port()}"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("ferhal-echo: --count -1: must be 0 (never) or more"), proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


class PtyEcho:
    """ferhal-echo with its stdout on a real pseudo-terminal (what a user's terminal is), read with deadlines."""

    def __init__(self, *args: str) -> None:
        import os
        import pty

        self.master, slave = pty.openpty()
        self.proc = subprocess.Popen([sys.executable, "-m", "ferhal.echo", *args], stdout=slave,
                                     stderr=subprocess.PIPE, text=True)
        os.close(slave)
        self.buf = b""

    def read_until(self, needle: bytes, timeout: float = 15.0, times: int = 1) -> bytes:
        import os
        import select

        deadline = time.monotonic() + timeout
        while self.buf.count(needle) < times:
            left = deadline - time.monotonic()
            if left <= 0:
                pytest.fail(f"{needle!r} x{times} not seen within {timeout:g} s; got {self.buf[-400:]!r}")
            ready, _, _ = select.select([self.master], [], [], min(left, 0.5))
            if ready:
                try:
                    self.buf += os.read(self.master, 65536)
                except OSError:
                    break
        return self.buf

    def close(self) -> int:
        import os

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=10)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(timeout=10)
            os.close(self.master)


def test_echo_marks_retained_messages(broker, echo_procs) -> None:
    with ferhal.connect(broker.url) as pub:
        pub.publish("ferhal/status/icub-driver", STATUS, qos=1, retain=True)
    e = Echo("ferhal/status/+", "--broker", broker.url, "-v")
    echo_procs.append(e)
    first = e.line()
    assert first.startswith("ferhal/status/icub-driver status icub-driver #1 ") and first.endswith(" [retained]")
    e.wait_listening()
    with ferhal.connect(broker.url) as pub:
        pub.publish("ferhal/status/icub-driver", STATUS.replace(seq=2), qos=1, retain=True)
    live = e.line()
    assert "#2 " in live and "retained" not in live  # a live message is forwarded with retain 0 (MQTT 3.3.1.3)
    e.stop()
    j = Echo("ferhal/status/+", "--broker", broker.url, "--json")
    echo_procs.append(j)
    row = json.loads(j.line())
    assert row["retained"] is True and row["seq"] == 2
    j.stop()


def test_echo_shows_raw_and_smoothed_category_side_by_side(broker, echo_procs) -> None:
    e = Echo("ferhal/expressions/+", "--broker", broker.url, "-v")
    echo_procs.append(e)
    e.wait_listening()
    msg = EXPR.replace(raw=Expression.SAD, valence=0.3, arousal=0.6, face=(10, 20, 30, 40), frame=9)
    with ferhal.connect(broker.url) as pub:
        pub.publish("ferhal/expressions/esr9", msg, qos=1)
    line = e.line()
    assert " category=happy raw=sad confidence=0.88 scores=[0.00,0.88,0.12,0.00,0.00,0.00,0.00,0.00] " in line
    # float16 on the wire: 0.3 is 0.2998..., 0.6 is 0.6001...
    assert line.endswith(" valence=0.30 arousal=0.60 face=[10,20,30,40] frame=9")
    e.stop()


def test_echo_escapes_control_characters_c1_included(broker, echo_procs) -> None:
    e = Echo("ferhal/status/+", "--broker", broker.url, "-v")
    echo_procs.append(e)
    e.wait_listening()
    evil = StatusMessage(state=State.FAULT, detail='a\x1b[2J\u009b31m"b\\\u202e\n', source="evil", seq=1, stamp=5)
    with ferhal.connect(broker.url) as pub:
        pub.publish("ferhal/status/evil", evil, qos=1)
    line = e.line()
    assert line.endswith(r' detail="a\x1b[2J\x9b31m\"b\\\u202e\n"')
    assert not any(ord(c) < 0x20 or 0x7F <= ord(c) <= 0x9F for c in line)
    e.stop()
    j = Echo("ferhal/status/+", "--broker", broker.url, "--json", "-v")
    echo_procs.append(j)
    j.wait_listening()
    with ferhal.connect(broker.url) as pub:
        pub.publish("ferhal/status/evil", evil, qos=1)
    raw_json = j.line()
    assert "\u009b" not in raw_json and "\\u009b" in raw_json and "\\u202e" in raw_json
    assert json.loads(raw_json)["detail"] == evil.detail
    j.stop()


def test_render_escapes_topics_and_reasons() -> None:
    from ferhal.bus.render import error_line, escape, to_line

    assert escape("ok/topic") == "ok/topic"
    assert escape("a\u009bb\x07c\x7f") == r"a\x9bb\x07c\x7f"
    assert to_line("ferhal/status/x\u009b[2J", STATUS).startswith(r"ferhal/status/x\x9b[2J status ")
    assert error_line("t\x1b", b"\x00", "bad \u0085 reason") == r"t\x1b undecodable (1 bytes): bad \x85 reason"


def test_echo_raw_prints_payloads_that_are_not_protocol_v1(broker, echo_procs) -> None:
    e = Echo("lab/#", "--broker", broker.url, "--raw", "-v")
    echo_procs.append(e)
    e.wait_listening()
    with ferhal.connect(broker.url) as pub:
        pub.publish("lab/text", b"temperature 21.5\x1b[0m", qos=1)
        pub.publish("lab/bin", b"\xff\x00\x01", qos=1)
    assert e.line() == r'lab/text "temperature 21.5\x1b[0m"'
    assert e.line() == "lab/bin <3 bytes> ff0001"
    e.stop()


def test_echo_raw_reads_sys_topics(broker, echo_procs) -> None:
    e = Echo("$SYS/broker/version", "--broker", broker.url, "--raw", "--count", "1")
    echo_procs.append(e)
    line = e.line(timeout=20)
    assert line.startswith('$SYS/broker/version "') and line.endswith(" [retained]")
    assert "undecodable" not in line
    assert e.proc.wait(timeout=10) == 0


def test_echo_stats_leaves_retained_messages_out_of_the_rates(broker, echo_procs) -> None:
    with ferhal.connect(broker.url) as pub:
        for i in range(3):
            pub.publish(f"ferhal/frames/cam{i}", FRAME, qos=1, retain=True)
    e = Echo("ferhal/frames/+", "--broker", broker.url, "--stats", "--interval", "0.5", "-v")
    echo_procs.append(e)
    e.wait_listening()
    with ferhal.connect(broker.url) as pub:
        for _ in range(5):
            pub.publish("ferhal/frames/cam0", FRAME, qos=1)
    live = retained = 0
    deadline = time.monotonic() + 15
    while (live < 5 or retained < 3) and time.monotonic() < deadline:
        line = e.line()
        if line.startswith("stats ") and "ferhal/frames/cam" in line:
            live += int(line.split("(")[1].split(" msgs")[0])
            if " retained" in line:
                retained += int(line.rsplit("+", 1)[1].split()[0])
                assert "cam0" in line or ": 0.00 msg/s" in line  # a topic with only retained: no rate
    assert (live, retained) == (5, 3)
    e.stop()


def test_echo_stats_redraws_in_place_on_a_terminal(broker) -> None:
    e = PtyEcho("ferhal/frames/+", "--broker", broker.url, "--stats", "--interval", "0.3")
    try:
        out = e.read_until(b"stats ", times=3)
        assert b"\x1b[1F\x1b[J" in out  # cursor up over the last report, clear, redraw
    finally:
        assert e.close() == 0


def test_echo_stats_without_a_terminal_prints_plain_lines(broker, echo_procs) -> None:
    e = Echo("ferhal/frames/+", "--broker", broker.url, "--stats", "--interval", "0.3", "-v")
    echo_procs.append(e)
    e.wait_listening()
    lines = [e.line() for _ in range(3)]
    assert all(line.startswith("stats ") and "\x1b" not in line for line in lines)
    e.stop()
