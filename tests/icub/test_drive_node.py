"""End to end: ``ferhal-drive icub`` on a real broker drives the mock board and reports its status."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import ferhal
from ferhal import Expression
from ferhal.firmware_mocks.icub_face import IcubFaceMock
from ferhal.protocol import ExpressionMessage, State, StatusMessage, now_us


def test_ferhal_drive_icub_follows_the_topic_and_reports_loss(broker, mock: IcubFaceMock, tmp_path: Path,
                                                              closing, wait_for) -> None:
    link = tmp_path / "ttyICUB"
    log = open(tmp_path / "drive.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "ferhal.drive", "icub", "--port", str(link), "--broker", broker.url],
        stdout=log, stderr=subprocess.STDOUT,
    )
    log.close()
    try:
        bus = closing(ferhal.connect(broker.url, node="icub-test"))
        statuses: list[StatusMessage] = []
        lock = threading.Lock()

        def on_status(_topic: str, message: object) -> None:
            if isinstance(message, StatusMessage):
                with lock:
                    statuses.append(message)

        def last_state() -> State | None:
            with lock:
                return statuses[-1].state if statuses else None

        bus.subscribe("ferhal/status/icub-driver", on_status)
        wait_for(lambda: last_state() == State.ONLINE, 20, "the node's online status")

        seq = 0

        def show(expression: Expression, face: dict[str, int | None]) -> None:
            # the node may subscribe just after it reports online: publish until the board shows it
            nonlocal seq
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                bus.publish("ferhal/expressions/icub",
                            ExpressionMessage(category=expression, source="esr9", seq=seq, stamp=now_us()))
                seq += 1
                if mock.wait_for(lambda m: m.state.codes == face, timeout=0.3):
                    return
            raise AssertionError(f"the board never showed {expression.name}: {mock.state}")

        show(Expression.HAPPY, {"L": 0x02, "R": 0x02, "M": 0x0B, "S": 0x70})
        show(Expression.ANGER, {"L": 0x01, "R": 0x01, "M": 0x38, "S": 0x70})
        mock.unplug()
        wait_for(lambda: last_state() == State.FAULT, 20, "a fault status after unplugging")
        with lock:
            assert "lost" in (statuses[-1].detail or "")
        mock.plug()  # blank board; the driver restores the face
        assert mock.wait_for(lambda m: m.state.codes == {"L": 0x01, "R": 0x01, "M": 0x38, "S": 0x70}, 20)
        wait_for(lambda: last_state() == State.ONLINE, 20, "online again after plugging back in")
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    assert proc.returncode == 0, (tmp_path / "drive.log").read_text()


def test_ferhal_drive_icub_exits_with_a_reason_when_the_port_cannot_open(broker, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ferhal.drive", "icub", "--port", str(tmp_path / "no-such-tty"),
         "--broker", broker.url, "-q"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 1
    assert "cannot open" in proc.stderr and "no-such-tty" in proc.stderr


def _one_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, text
    return lines[0]


def test_a_missing_board_names_the_likely_causes(broker, tmp_path: Path) -> None:
    port = str(tmp_path / "ttyNOPE")
    proc = subprocess.run([sys.executable, "-m", "ferhal.drive", "icub", "--port", port, "--broker", broker.url],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    line = _one_line(proc.stderr)
    assert port in line and "dialout" in line and "ferhal-mock icub-face" in line, line


def test_no_broker_says_how_to_start_one(mock: IcubFaceMock, dead_port) -> None:
    url = f"mqtt://127.0.0.1:{dead_port()}"
    proc = subprocess.run([sys.executable, "-m", "ferhal.drive", "icub", "--port", mock.path, "--broker", url],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    line = _one_line(proc.stderr)
    assert "cannot reach broker" in line and "ferhal-broker" in line and "--broker" in line, line
    assert "--wait" in line


def test_a_bad_option_of_the_driver_is_exit_2(broker, mock: IcubFaceMock, tmp_path: Path) -> None:
    mapping = tmp_path / "bad.toml"
    mapping.write_text('[happy]\nemotion = "nosuch"\n')
    proc = subprocess.run([sys.executable, "-m", "ferhal.drive", "icub", "--port", mock.path, "--mapping",
                           str(mapping), "--broker", broker.url, "--wait"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2  # a configuration error found at open: not retried, even with --wait
    assert "'nosuch'" in _one_line(proc.stderr)


def test_wait_waits_for_the_broker_and_then_the_board(broker, tmp_path: Path, closing, wait_for) -> None:
    broker.stop()  # nothing listens on its port until the node is waiting
    link = tmp_path / "ttyLATE"
    log_path = tmp_path / "drive.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "ferhal.drive", "icub", "--port", str(link), "--broker", broker.url, "--wait"],
            stdout=log, stderr=subprocess.STDOUT,
        )
    board = IcubFaceMock(link=link)
    try:
        wait_for(lambda: "waiting for it (--wait)" in log_path.read_text(), 20, "the wait-for-broker line")
        broker.start()
        bus = closing(ferhal.connect(broker.url))
        statuses: list[StatusMessage] = []
        bus.subscribe("ferhal/status/icub-driver", lambda _t, m: statuses.append(m))
        wait_for(lambda: statuses and statuses[-1].state is State.FAULT, 20, "a fault while the board is away")
        assert "waiting for the device" in (statuses[-1].detail or "")
        board.start()
        wait_for(lambda: statuses[-1].state is State.ONLINE, 20, "online once the board is there")
        assert [m.state for m in statuses] == [State.FAULT, State.ONLINE]  # the fault said once
        happy = {"L": 0x02, "R": 0x02, "M": 0x0B, "S": 0x70}
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and board.state.codes != happy:
            bus.publish("ferhal/expressions/icub", ExpressionMessage(category=Expression.HAPPY, source="t"))
            board.wait_for(lambda m: m.state.codes == happy, timeout=0.3)
        assert board.state.codes == happy
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        board.close()
        broker.stop()
    assert proc.returncode == 0, log_path.read_text()
    assert "Traceback" not in log_path.read_text()


def test_a_node_stopped_before_its_board_came_leaves_no_status(broker, tmp_path: Path, closing, wait_for) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "ferhal.drive", "icub", "--port", str(tmp_path / "ttyNEVER"),
                             "--broker", broker.url, "--wait", "--node", "never-driver"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        bus = closing(ferhal.connect(broker.url))
        seen: list[object] = []
        bus.subscribe("ferhal/status/never-driver", lambda _t, m: seen.append(m), raw=True)
        wait_for(lambda: seen, 20, "the waiting status")
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=15) == 0
    late: list[object] = []
    marker: list[object] = []
    bus.publish("ferhal/test/marker", b"m", qos=1, retain=True)
    other = closing(ferhal.connect(broker.url))
    other.subscribe("ferhal/status/never-driver", lambda _t, p: late.append(p), raw=True)
    other.subscribe("ferhal/test/marker", lambda _t, p: marker.append(p), raw=True)
    wait_for(lambda: marker, what="the marker")
    assert late == []  # no "offline" left behind for a node that never ran its board
