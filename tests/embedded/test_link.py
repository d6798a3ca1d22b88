"""ferhal-link: the bridge core against the LED-board mock (pty and CAN), and end to end over a broker."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

import ferhal
from ferhal import Expression
from ferhal.link import CanDevice, LinkBridge, LinkRunner, SerialDevice
from ferhal.protocol import ExpressionMessage, State, StatusMessage, frame


class Recorder:
    """A publish callable that keeps what it was given."""

    def __init__(self) -> None:
        self.items: list[tuple[str, object, bool]] = []
        self.lock = threading.Lock()

    def __call__(self, topic: str, msg: object, retain: bool) -> None:
        with self.lock:
            self.items.append((topic, msg, retain))

    def statuses(self) -> list[StatusMessage]:
        with self.lock:
            return [m for _, m, _ in self.items if isinstance(m, StatusMessage)]


def expr(category: Expression, seq: int = 0) -> ExpressionMessage:
    return ExpressionMessage(category=category, source="esr9", seq=seq, stamp=1)


def test_bridge_to_a_pty_board_survives_the_board_going_away(tmp_path: Path, wait_for, boards) -> None:
    """Via a symlink (a stable device path, as udev gives), the board is killed and replaced."""
    link_path = tmp_path / "ttyBOARD"
    board, pty = boards.start("--name", "board", "--heartbeat", "0.2")
    os.symlink(pty, link_path)
    rec = Recorder()
    bridge = LinkBridge("board", rec)
    stop = threading.Event()
    runner = LinkRunner(bridge, lambda: SerialDevice(str(link_path), 115200), stop, backoff_min=0.05,
                        backoff_max=0.2)
    thread = threading.Thread(target=runner.run, daemon=True)
    thread.start()
    try:
        wait_for(lambda: any("showing off" in (m.detail or "") for m in rec.statuses()), what="first status")
        assert all(t == "ferhal/status/board" and retain for t, _, retain in rec.items)
        assert bridge.deliver(expr(Expression.SURPRISE))
        wait_for(lambda: any("showing surprise" in (m.detail or "") for m in rec.statuses()), what="surprise")

        assert boards.stop(board, signal.SIGKILL) != 0  # the board vanishes without a goodbye
        wait_for(lambda: any(m.state is State.OFFLINE and "link lost" in (m.detail or "")
                             for m in rec.statuses()), what="offline status on behalf of the board")
        assert not bridge.deliver(expr(Expression.SAD))  # nobody to deliver to: counted
        assert bridge.counts["down_dropped"] >= 1

        board, pty = boards.start("--name", "board", "--heartbeat", "0.2")
        os.unlink(link_path)
        os.symlink(pty, link_path)
        wait_for(lambda: runner.opens >= 2, what="reopen")
        n = len(rec.statuses())
        wait_for(lambda: len(rec.statuses()) > n, what="status from the new board")
        wait_for(lambda: bridge.deliver(expr(Expression.FEAR)) and any(
            "showing fear" in (m.detail or "") for m in rec.statuses()[n:]), what="fear on the new board")
    finally:
        stop.set()
        thread.join(timeout=10)
        boards.stop(board)
    assert not thread.is_alive()


def test_serial_device_counts_bad_frames_and_keeps_the_next() -> None:
    master, slave = os.openpty()
    import tty

    tty.setraw(slave)
    dev = SerialDevice(os.ttyname(slave), 115200)
    try:
        good = StatusMessage(state=State.FAULT, detail="x", source="dev", seq=1, stamp=2)
        bad = bytearray(frame(good))
        bad[2] ^= 0xFF
        os.write(master, bytes(bad) + b"\x07junk\x00" + frame(good))
        got: list[object] = []
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            got += dev.recv(0.1)
        assert got == [good]
        assert dev.dropped == 2
    finally:
        dev.close()
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_bridge_to_a_can_board(fd: bool, wait_for) -> None:
    from ferhal.firmware_mocks import led_board

    channel = f"link-{uuid.uuid4().hex[:8]}"
    transport = led_board.CanTransport("virtual", channel, 0x7E0, 0x7E8, False, fd)
    board_stop = threading.Event()
    board = threading.Thread(target=led_board.run, args=(led_board.LedBoard(name="canb"), transport, board_stop, 0.2),
                             daemon=True)
    board.start()
    rec = Recorder()
    bridge = LinkBridge("canb", rec)
    stop = threading.Event()
    runner = LinkRunner(bridge, lambda: CanDevice(interface="virtual", channel=channel, rx_id=0x7E8, tx_id=0x7E0,
                                                  fd=fd), stop)
    thread = threading.Thread(target=runner.run, daemon=True)
    thread.start()
    try:
        wait_for(lambda: bridge.device is not None and rec.statuses(), what="CAN board status")
        assert bridge.deliver(expr(Expression.DISGUST))
        wait_for(lambda: any("showing disgust #32cd32" in (m.detail or "") for m in rec.statuses()), what="disgust")
    finally:
        stop.set()
        thread.join(timeout=10)
        board_stop.set()
        board.join(timeout=10)
        transport.close()


def _start_link(log: Path, *args: str) -> subprocess.Popen[str]:
    """ferhal-link with its output in a file (a pipe nobody reads could fill up and stall it)."""
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "ferhal.link", *args], stdout=out, stderr=subprocess.STDOUT,
                                text=True)


def test_ferhal_link_end_to_end_over_a_broker(broker, closing, wait_for, tmp_path: Path, boards) -> None:
    """ferhal-link as a process between a pty board and the broker; the test speaks only to the bus."""
    board, pty = boards.start("--name", "led1", "--heartbeat", "0.3")
    link = _start_link(tmp_path / "link.log", "--serial", pty, "--name", "led1", "--broker", broker.url, "-v")
    try:
        bus = closing(ferhal.connect(broker.url, node="e2e-test"))
        seen: list[StatusMessage] = []
        bus.subscribe("ferhal/status/led1", lambda _t, m: seen.append(m))
        wait_for(lambda: any(m.source == "led1-link" and m.state is State.ONLINE and "(from led1 seq" in m.detail
                             for m in seen), what="board online, relayed by the link")
        wait_for(lambda: bus.publish("ferhal/expressions/led1", expr(Expression.HAPPY)) and any(
            "showing happy #ffd700" in (m.detail or "") for m in seen), what="happy via the bus")
        link_status: list[StatusMessage] = []
        bus.subscribe("ferhal/status/led1-link", lambda _t, m: link_status.append(m))
        wait_for(lambda: any(m.state is State.ONLINE for m in link_status), what="the link's own status")
        assert boards.stop(link) == 0
        wait_for(lambda: any(m.state is State.OFFLINE and "stopped" in (m.detail or "") for m in seen),
                 what="the board's offline status at link stop")
        # retained: a late subscriber still learns the board is offline
        late = closing(ferhal.connect(broker.url, node="late"))
        got: list[StatusMessage] = []
        late.subscribe("ferhal/status/led1", lambda _t, m: got.append(m))
        wait_for(lambda: got, what="retained status")
        assert got[-1].state is State.OFFLINE
    finally:
        boards.stop(link)
        boards.stop(board)


def test_ferhal_link_refuses_bad_arguments() -> None:
    proc = subprocess.run([sys.executable, "-m", "ferhal.link", "--serial", "loop://", "--name", "Bad Name"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "Bad Name" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = subprocess.run([sys.executable, "-m", "ferhal.link", "--name", "x"], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 2  # argparse: --serial or --can-channel is required


def test_ferhal_link_counts_bad_frames_and_routes_by_kind(broker, closing, wait_for, tmp_path: Path, boards) -> None:
    """The test is the device (the master side of a pty): garbage and messages up, expressions down."""
    import tty

    from ferhal.protocol import Deframer

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    link = _start_link(tmp_path / "link.log", "--serial", path, "--name", "dev", "--broker", broker.url)
    try:
        bus = closing(ferhal.connect(broker.url, node="e2e-dev"))
        got: list[tuple[str, object]] = []
        bus.subscribe("ferhal/#", lambda t, m: got.append((t, m)))
        wait_for(lambda: any(t == "ferhal/status/dev-link" and m.state is State.ONLINE for t, m in got),
                 what="link online")
        status = StatusMessage(state=State.ONLINE, detail="hello", source="dev", seq=1, stamp=2)
        up = expr(Expression.SAD, 5)
        bad = bytearray(frame(status))
        bad[4] ^= 0x01
        burst = b"\x09not cobs\x00" + bytes(bad) + frame(status) + frame(up)
        reference = Deframer()
        assert reference.feed(burst) == [status, up]
        os.write(master, burst)
        wait_for(lambda: any(t == "ferhal/status/dev" and m.detail == "hello (from dev seq 1 stamp 2)"
                             and m.source == "dev-link" for t, m in got), what="device status on its topic")
        wait_for(lambda: ("ferhal/devices/dev", up) in got, what="device expression on the up topic")
        bad_frames = f"bad frames {reference.dropped}"
        wait_for(lambda: any(t == "ferhal/status/dev-link" and bad_frames in (m.detail or "") for t, m in got),
                 what="bad frames counted in the link's status")
        down = expr(Expression.HAPPY, 9)
        d = Deframer()
        received: list[object] = []

        def device_got_it() -> bool:
            bus.publish("ferhal/expressions/dev", down)
            import select

            while select.select([master], [], [], 0.1)[0]:
                received.extend(d.feed(os.read(master, 4096)))
            return down in received

        wait_for(device_got_it, what="expression delivered to the device")
        assert boards.stop(link) == 0
    finally:
        boards.stop(link)
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize(
    ("args", "rule"),
    [
        (["--rx-id", "0x900"], "rx_id = 2304: must be a 11-bit arbitration ID"),
        (["--rx-id", "0x7E0"], "a link needs two different IDs"),
    ],
)
def test_link_refuses_bad_can_ids_in_one_line(dead_port, args, rule) -> None:
    # a bad ID raised ValueError inside the reopen loop: a traceback, after connecting to the broker
    proc = subprocess.run(
        [sys.executable, "-m", "ferhal.link", "--can-interface", "virtual", "--can-channel", "x", "--name", "dev",
         "--broker", f"mqtt://127.0.0.1:{dead_port()}", *args],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2, proc.stderr  # a configuration error
    assert rule in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_a_heartbeat_never_republishes_a_status_older_than_the_one_relayed_meanwhile() -> None:
    """The retained status topic keeps the last publication: a heartbeat built from the old status
    must not reach the bus after a newer status the device sent meanwhile (nor with a lower seq)."""
    in_heartbeat = threading.Event()
    release = threading.Event()
    published: list[StatusMessage] = []
    lock = threading.Lock()

    def publish(topic: str, msg: object, retain: bool) -> None:
        if threading.current_thread().name == "beat" and isinstance(msg, StatusMessage):
            in_heartbeat.set()
            assert release.wait(10)
        with lock:
            published.append(msg)  # type: ignore[arg-type]

    bridge = LinkBridge("board", publish)
    bridge.from_device(StatusMessage(state=State.ONLINE, detail="showing off", source="board", seq=1, stamp=1))
    beat = threading.Thread(target=bridge.heartbeat, args=(0.0,), name="beat", daemon=True)
    beat.start()
    assert in_heartbeat.wait(10)  # the heartbeat has built its message and is publishing it
    relay = threading.Thread(target=bridge.from_device, daemon=True,
                             args=(StatusMessage(state=State.FAULT, detail="lid jammed", source="board", seq=2,
                                                 stamp=2),))
    relay.start()
    relay.join(0.5)  # without the fix the newer status goes out now, before the heartbeat's
    release.set()
    beat.join(10)
    relay.join(10)
    assert not beat.is_alive() and not relay.is_alive()
    assert [m.state for m in published] == [State.ONLINE, State.ONLINE, State.FAULT]
    assert "lid jammed" in (published[-1].detail or "")
    seqs = [m.seq for m in published]
    assert seqs == sorted(seqs) and len(set(seqs)) == 3
