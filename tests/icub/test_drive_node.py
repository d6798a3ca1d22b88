"""End to end: ``ferhal-drive icub`` on a real broker drives the mock board and reports its status."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from ferhal.firmware_mocks.icub_face import IcubFaceMock
from ferhal.protocol import ExpressionMessage, State, StatusMessage, now_us

import ferhal
from ferhal import Expression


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
