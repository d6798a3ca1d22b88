"""ferhal-link as a user meets it: fail fast or --wait, configuration errors, missing extras, a device
that stops reading, and statuses relayed in the link's own name."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import tty
from pathlib import Path

import pytest

import ferhal
from ferhal.protocol import Deframer, Encoding, FrameMessage, State, StatusMessage, frame


def _link(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ferhal.link", *args], capture_output=True, text=True,
                          timeout=timeout)


def _one_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


def _start(log: Path, *args: str) -> subprocess.Popen[bytes]:
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "ferhal.link", *args], stdout=out, stderr=subprocess.STDOUT)


def _stop(proc: subprocess.Popen[bytes]) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait(timeout=10)


class Seen:
    def __init__(self) -> None:
        self.items: list[tuple[str, object]] = []
        self.lock = threading.Lock()

    def __call__(self, topic: str, msg: object) -> None:
        with self.lock:
            self.items.append((topic, msg))

    def on(self, topic: str) -> list[StatusMessage]:
        with self.lock:
            return [m for t, m in self.items if t == topic and isinstance(m, StatusMessage)]


def test_a_missing_device_fails_fast_naming_the_causes(broker, tmp_path: Path) -> None:
    port = str(tmp_path / "ttyNONE")
    proc = _link("--serial", port, "--name", "dev", "--broker", broker.url)
    assert proc.returncode == 1
    line = _one_line(proc.stderr)
    assert port in line and "dialout" in line and "ferhal-mock led-board" in line and "--wait" in line, line


def test_no_broker_says_how_to_start_one(dead_port) -> None:
    proc = _link("--serial", "loop://", "--name", "dev", "--broker", f"mqtt://127.0.0.1:{dead_port()}")
    assert proc.returncode == 1
    line = _one_line(proc.stderr)
    assert "cannot reach broker" in line and "`ferhal-broker`" in line and "--broker" in line, line


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--serial", "loop://", "--baud", "0"], "--baud"),
        (["--serial", "nosuchscheme://x"], "nosuchscheme"),
        (["--can-interface", "nosuch", "--can-channel", "x"], "unknown CAN interface 'nosuch'"),
        (["--can-interface", "virtual", "--can-channel", "x", "--rx-id", "0x7E0"], "two different IDs"),
        (["--serial", "loop://", "--name", "Bad Name"], "Bad Name"),
    ],
)
def test_permanent_configuration_errors_are_one_line_and_exit_2(broker, args: list[str], says: str) -> None:
    full = [*args] if "--name" in args else [*args, "--name", "dev"]
    proc = _link(*full, "--broker", broker.url, "--wait")  # --wait must not retry a configuration error
    assert proc.returncode == 2, proc.stderr
    assert says in _one_line(proc.stderr)


def test_a_missing_can_extra_is_one_line_naming_it(broker) -> None:
    code = ("import sys; sys.modules['isotp'] = None; from ferhal.link import main; "
            "sys.exit(main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "--can-channel", "vcan0", "--name", "dev", "--broker",
                           broker.url], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "pip install 'ferhal[can]'" in _one_line(proc.stderr)


def test_wait_waits_for_the_device(broker, boards, tmp_path: Path, closing, wait_for) -> None:
    path = tmp_path / "ttyLATER"
    link = _start(tmp_path / "link.log", "--serial", str(path), "--name", "late", "--broker", broker.url, "--wait")
    try:
        seen = Seen()
        closing(ferhal.connect(broker.url)).subscribe("ferhal/status/+", seen)
        wait_for(lambda: seen.on("ferhal/status/late-link"), 20, "the link's waiting status")
        own = seen.on("ferhal/status/late-link")[-1]
        assert own.state is State.FAULT and "waiting" in (own.detail or "")
        assert link.poll() is None  # still there, waiting
        board, pty = boards.start("--name", "late", "--heartbeat", "0.3")
        os.symlink(pty, path)
        wait_for(lambda: any(m.state is State.ONLINE and "showing" in (m.detail or "")
                             for m in seen.on("ferhal/status/late")), 20, "the board's status through the link")
        assert _stop(link) == 0
    finally:
        _stop(link)


def test_relayed_statuses_are_resequenced_in_the_links_name(broker, closing, wait_for, tmp_path: Path) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    link = _start(tmp_path / "link.log", "--serial", os.ttyname(slave), "--name", "dev", "--broker", broker.url)
    try:
        seen = Seen()
        closing(ferhal.connect(broker.url)).subscribe("ferhal/status/+", seen)
        wait_for(lambda: any(m.state is State.ONLINE for m in seen.on("ferhal/status/dev-link")), 20, "link online")
        for seq, detail in ((900, "first"), (3, "second")):  # the device restarted: its own seq went back
            os.write(master, frame(StatusMessage(state=State.ONLINE, detail=detail, source="board7", seq=seq,
                                                 stamp=1234)))
            wait_for(lambda d=detail: any(d in (m.detail or "") for m in seen.on("ferhal/status/dev")),
                     what=f"the {detail} status relayed")
        first, second = [m for m in seen.on("ferhal/status/dev") if "first" in (m.detail or "")
                         or "second" in (m.detail or "")]
        assert first.source == second.source == "dev-link"  # the link speaks for the device
        assert 0 < (second.seq - first.seq) % 2**32 < 2**31  # re-sequenced: never backwards
        assert "board7" in first.detail and "seq 900" in first.detail and "stamp 1234" in first.detail
        assert first.detail.startswith("first")
    finally:
        _stop(link)
        os.close(master)
        os.close(slave)


def test_a_device_that_stops_reading_does_not_freeze_its_messages_to_the_bus(broker, closing, wait_for,
                                                                             tmp_path: Path) -> None:
    """The test is the device; it never reads, so the pty fills and every write to it blocks."""
    master, slave = os.openpty()
    tty.setraw(slave)
    link = _start(tmp_path / "link.log", "--serial", os.ttyname(slave), "--name", "stuck", "--broker", broker.url)
    try:
        seen = Seen()
        bus = closing(ferhal.connect(broker.url))
        bus.subscribe("ferhal/status/+", seen)
        wait_for(lambda: any(m.state is State.ONLINE for m in seen.on("ferhal/status/stuck-link")), 20, "online")
        big = FrameMessage(width=60, height=60, encoding=Encoding.MONO8, data=bytes(3600), source="cam", seq=0)
        for i in range(400):  # about 1.4 MB (each under the 4 KiB topic limit) towards a device that takes nothing
            bus.publish("ferhal/expressions/stuck", big.replace(seq=i))
        assert bus.flush(10)
        for i in range(3):
            os.write(master, frame(StatusMessage(state=State.ONLINE, detail=f"still here {i}", source="stuck",
                                                 seq=i, stamp=1)))
            wait_for(lambda i=i: any(f"still here {i}" in (m.detail or "") for m in seen.on("ferhal/status/stuck")),
                     what=f"device status {i} on the bus while the device is not reading")
        wait_for(lambda: any("dropped" in (m.detail or "") and "dropped 0 " not in (m.detail or "")
                             for m in seen.on("ferhal/status/stuck-link")), what="the drops reported")
        # the device reads again: what the link sends from now on arrives whole (a write that timed out
        # may have left a partial frame, which the device drops as a bad frame and resynchronises)
        marker = StatusMessage(state=State.ONLINE, detail="marker", source="t", seq=1, stamp=1)
        d = Deframer(max_message_size=1 << 16)
        got: list[object] = []

        def device_got_marker() -> bool:
            bus.publish("ferhal/expressions/stuck", marker)
            while select.select([master], [], [], 0.05)[0]:
                got.extend(d.feed(os.read(master, 65536)))
            return marker in got

        wait_for(device_got_marker, 30, "the marker at the device after it reads again")
    finally:
        assert _stop(link) == 0, (tmp_path / "link.log").read_text()[-3000:]
        os.close(master)
        os.close(slave)


class Published:
    def __init__(self) -> None:
        self.items: list[tuple[str, object, bool]] = []

    def __call__(self, topic: str, msg: object, retain: bool) -> None:
        self.items.append((topic, msg, retain))


def test_the_bridge_repeats_a_quiet_devices_last_status_as_a_heartbeat() -> None:
    from ferhal.link import LinkBridge

    pub = Published()
    bridge = LinkBridge("quiet", pub)
    bridge.heartbeat(0.0)
    assert pub.items == []  # nothing relayed yet: nothing to repeat
    bridge.device_lost("unplugged")
    bridge.heartbeat(3600.0)  # not quiet for an hour yet
    assert len(pub.items) == 1
    bridge.heartbeat(0.0)
    (t1, m1, r1), (t2, m2, r2) = pub.items
    assert t1 == t2 == "ferhal/status/quiet" and r1 and r2
    assert (m2.state, m2.detail, m2.source) == (State.OFFLINE, "link lost: unplugged", "quiet-link")
    assert 0 < (m2.seq - m1.seq) % 2**32 < 2**31 and m2.stamp >= m1.stamp


def test_a_device_that_never_connected_leaves_no_status_at_a_clean_stop() -> None:
    from ferhal.link import LinkBridge

    pub = Published()
    bridge = LinkBridge("never", pub)
    bridge.device_lost("cannot open serial port")
    bridge.goodbye()
    assert pub.items[-1] == ("ferhal/status/never", b"", True)  # an empty retained payload clears it
    seen = LinkBridge("seen", pub)
    seen.attach(object())  # type: ignore[arg-type]
    seen.attach(None)
    seen.goodbye()
    assert pub.items[-1][1].state is State.OFFLINE and "ferhal-link stopped" in pub.items[-1][1].detail


def test_bad_baud_and_backoff_are_usage_errors(dead_port) -> None:
    url = f"mqtt://127.0.0.1:{dead_port()}"  # never reached: the options are refused first
    for option, value, rule in (
        ("--baud", "0", "--baud 0: a baud rate must be a positive number of bits per second"),
        ("--baud", "-9600", "--baud -9600: a baud rate must be a positive number of bits per second"),
        ("--backoff-max", "0", "--backoff-max 0.0: must be a finite number of seconds > 0"),
        ("--backoff-max", "inf", "--backoff-max inf: must be a finite number of seconds > 0"),
        ("--backoff-max", "nan", "--backoff-max nan: must be a finite number of seconds > 0"),
    ):
        proc = _link("--serial", "loop://", "--name", "dev", option, value, "--broker", url)
        assert proc.returncode == 2, proc.stderr
        assert _one_line(proc.stderr) == f"ferhal-link: {rule}", proc.stderr


def test_a_can_interface_that_is_not_there_names_the_fix(broker) -> None:
    proc = _link("--can-channel", "nosuchcan0", "--can-interface", "socketcan", "--name", "dev",
                 "--broker", broker.url)
    assert proc.returncode == 1, proc.stderr
    line = _one_line(proc.stderr)
    assert "cannot open CAN socketcan:nosuchcan0" in line and "(is the interface up? ip link set <channel> up)" in line
