"""End to end: every node of the lab example as its own ``ferhal run`` process, on a real broker.

Faces go in as camera frames (the bundled photographs); bytes come out on the iCub mock's pty and
``fadeRGB`` calls at the NAOqi mock; for both camera sources the example offers to choose here.
A node killed hard and started again rejoins and shows the current expression.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ferhal.demo import prepare_scenes
from ferhal.firmware_mocks.icub_face import IcubFaceMock
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "icub-pepper-lab.toml"
NODES = ("pc-a", "s-1", "pc-icub", "pc-pepper", "pc-webcam")
HAPPY_MOUTH, NEUTRAL_MOUTH = 0x0B, 0x08
GREEN, WHITE = 0x00FF00, 0xFFFFFF


def _poll(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.05)


def _fades(mock: NaoqiLedsMock, colour: int) -> int:
    return sum(1 for c in mock.calls if c.method == "fadeRGB" and c.args[0] == "FaceLeds" and c.args[1] == colour)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("scenes")
    prepare_scenes(folder, fps=10, hold=2.0)
    return folder


@pytest.mark.parametrize("cam_source", ["webcam", "pepper"])
def test_lab_topology_end_to_end(cam_source: str, scenes: Path, broker, tmp_path: Path) -> None:
    if not EXAMPLE.exists():
        pytest.skip(f"{EXAMPLE} is not beside the tests (run from a checkout)")
    link = tmp_path / "ttyICUB"
    icub = IcubFaceMock(link=link).start()
    pepper = NaoqiLedsMock()
    pepper.start()
    sets = {
        "broker": broker.url, "cam_source": cam_source, "webcam": str(scenes), "pepper_camera": str(scenes),
        "icub_port": str(link), "pepper_url": pepper.url,
    }
    args = [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]
    procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(node: str) -> None:
        log = open(tmp_path / f"{node}.log", "ab")
        procs[node] = subprocess.Popen(
            [sys.executable, "-m", "ferhal.cli", "run", str(EXAMPLE), "--node", node, "-q", *args],
            stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path,
        )
        log.close()

    try:
        for node in NODES:
            start(node)
        _poll(lambda: icub.state.mouth == HAPPY_MOUTH, 60, "the iCub to smile")
        _poll(lambda: icub.state.mouth == NEUTRAL_MOUTH and icub.state.left == 0x02, 30, "the iCub neutral")
        _poll(lambda: _fades(pepper, GREEN) >= 1 and _fades(pepper, WHITE) >= 1, 30, "Pepper green and white")
        assert "M0B" in icub.commands and "L02" in icub.commands
        assert icub.errors.get("garbled", 0) == 0
        assert all(c.error is None for c in pepper.calls if c.method == "fadeRGB")

        # a node killed hard and started again rejoins: the iCub gets its face written again
        procs["pc-icub"].send_signal(signal.SIGKILL)
        procs["pc-icub"].wait(timeout=10)
        _poll(lambda: not icub.host_open, 15, "the iCub driver to let go of the pty")
        before = len(icub.commands)
        start("pc-icub")
        _poll(lambda: len(icub.commands) > before, 60, "the restarted iCub node to write the face")
        _poll(lambda: icub.state.mouth in (HAPPY_MOUTH, NEUTRAL_MOUTH), 30, "a face after the restart")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        pepper.stop()
        icub.close()
        for name in NODES:
            if os.path.exists(tmp_path / f"{name}.log"):
                print(name, (tmp_path / f"{name}.log").read_text()[-1500:])
