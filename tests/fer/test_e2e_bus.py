"""ferhal-cam -> mosquitto -> ferhal-fer -> mosquitto, observed with a plain paho client."""

from __future__ import annotations

import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest

from ferhal import Expression
from ferhal.protocol import ExpressionMessage, State, StatusMessage, decode

MOSQUITTO = shutil.which("mosquitto") or (
    "/usr/sbin/mosquitto" if os.path.exists("/usr/sbin/mosquitto") else None
)

pytestmark = pytest.mark.skipif(MOSQUITTO is None, reason="mosquitto not installed (apt-get install mosquitto)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)
        return -9


@pytest.fixture
def broker(tmp_path):
    def up(port: int) -> bool:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return True
        except OSError:
            return False

    # the port is picked, released, then bound by mosquitto: if another program took it meanwhile
    # (mosquitto exits), pick another, up to 3 times
    for _attempt in range(3):
        port = _free_port()
        conf = tmp_path / "mosquitto.conf"  # loopback only (``-p`` alone listens on every interface)
        conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n")
        proc = subprocess.Popen(
            [MOSQUITTO, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        deadline = time.monotonic() + 10
        while proc.poll() is None and not up(port) and time.monotonic() < deadline:
            time.sleep(0.05)
        if proc.poll() is None and up(port):
            break
        _stop(proc)
    else:
        raise AssertionError("mosquitto would not start on a free port in 3 attempts")
    try:
        yield port
    finally:
        _stop(proc)


def test_cam_to_fer_through_the_broker(broker, faces_dir, tmp_path):
    import paho.mqtt.client as mqtt

    got: queue.Queue = queue.Queue(maxsize=1000)
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="fer-e2e-observer")
    client.on_message = lambda _c, _u, m: got.put((m.topic, decode(m.payload)))
    client.connect("127.0.0.1", broker)
    client.subscribe([("ferhal/expressions/esr9", 0), ("ferhal/status/fer", 0)])
    client.loop_start()
    url = f"mqtt://127.0.0.1:{broker}"
    # logs go to files: a pipe nobody reads until the end could fill and stall the process
    fer_log, cam_log = tmp_path / "fer.log", tmp_path / "cam.log"
    with open(fer_log, "wb") as log:
        fer = subprocess.Popen(
            [sys.executable, "-m", "ferhal.fer.node", "--broker", url, "--status-interval", "0.5"],
            stderr=log,
        )
    cam = None
    try:
        statuses: list[StatusMessage] = []
        expressions: list[ExpressionMessage] = []

        def drain() -> None:
            while not got.empty():
                topic, msg = got.get_nowait()
                (statuses if topic.startswith("ferhal/status") else expressions).append(msg)

        def online() -> bool:
            drain()
            return any(s.state == State.ONLINE for s in statuses)

        _wait(online, 30, "ferhal-fer online status")
        with open(cam_log, "wb") as log:
            cam = subprocess.Popen(
                [sys.executable, "-m", "ferhal.fer.cam", str(faces_dir / "astronaut.png"), "--loop",
                 "--fps", "10", "--size", "native", "--camera", "esr9", "--broker", url],
                stderr=log,
            )

        def enough() -> bool:
            drain()
            return len(expressions) >= 4

        _wait(enough, 60, "4 expression messages")
        assert all(m.raw == Expression.HAPPY for m in expressions)
        assert expressions[-1].category == Expression.HAPPY  # 3 of the last 6 are Happy by now
        frames = [m.frame for m in expressions]
        assert frames == sorted(frames) and len(set(frames)) == len(frames)
        assert all(m.stamp <= time.time_ns() // 1000 for m in expressions)
        _wait(lambda: (drain(), any("fps" in (s.detail or "") for s in statuses))[1], 10, "a status with fps")
    finally:
        client.loop_stop()
        client.disconnect()
        rc_cam = _stop(cam) if cam else 0
        rc_fer = _stop(fer)
    assert rc_cam == 0, cam_log.read_text(errors="replace") if cam else ""
    assert rc_fer == 0, fer_log.read_text(errors="replace")
