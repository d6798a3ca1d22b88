"""ferhal-drive publishes, retained, what each robot shows on ferhal/shown/<robot> (docs/PROTOCOL.md §1)."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import ferhal
from ferhal.firmware_mocks.icub_face import IcubFaceMock
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock
from ferhal.protocol import Expression, ExpressionMessage, now_us


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _show_until_shown(bus, robot: str, category: Expression, got: dict, lock: threading.Lock) -> ExpressionMessage:
    """Publish ``category`` to the robot until its shown message says so (the node may subscribe late)."""
    deadline = time.monotonic() + 20
    seq = 0
    while time.monotonic() < deadline:
        stamp = now_us()
        bus.publish(f"ferhal/expressions/{robot}",
                    ExpressionMessage(category=category, source="esr9", seq=seq, stamp=stamp, frame=42))
        seq += 1
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            with lock:
                m = got.get(robot)
            if m is not None and m.category == category and m.stamp == stamp:
                return m
            time.sleep(0.02)
    raise AssertionError(f"no shown message for {category.name} on ferhal/shown/{robot}")


def _watch(bus) -> tuple[dict, threading.Lock]:
    got: dict[str, ExpressionMessage] = {}
    lock = threading.Lock()

    def on(topic: str, m: object) -> None:
        if isinstance(m, ExpressionMessage):
            with lock:
                got[topic.rsplit("/", 1)[-1]] = m

    bus.subscribe("ferhal/shown/+", on)
    return got, lock


def test_icub_driver_publishes_the_board_commands_it_shows(broker, tmp_path: Path, closing) -> None:
    mock = IcubFaceMock(link=tmp_path / "tty").start()
    proc = subprocess.Popen([sys.executable, "-m", "ferhal.drive", "icub", "--port", str(tmp_path / "tty"),
                             "--broker", broker.url, "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        bus = closing(ferhal.connect(broker.url, node="shown-test"))
        got, lock = _watch(bus)
        m = _show_until_shown(bus, "icub", Expression.HAPPY, got, lock)
        # docs/HARDWARE.md §2: Happy is hap on L, R, M, S = 02 02 0B 70
        assert m.source == "icub" and m.commands == ("L02", "R02", "M0B", "S70") and m.frame == 42
        assert m.shown_at is not None and m.shown_at >= m.stamp
        assert mock.state.codes == {"L": 0x02, "R": 0x02, "M": 0x0B, "S": 0x70}
        m = _show_until_shown(bus, "icub", Expression.ANGER, got, lock)
        assert m.commands == ("L01", "R01", "M38", "S70")  # anger leaves the eyelids as they were
        # retained: a subscriber that comes later gets the last one at once
        late = closing(ferhal.connect(broker.url, node="shown-late"))
        late_got, late_lock = _watch(late)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and "icub" not in late_got:
            time.sleep(0.02)
        with late_lock:
            assert late_got["icub"].commands == ("L01", "R01", "M38", "S70")
    finally:
        _stop(proc)
        mock.close()


@pytest.fixture
def naoqi() -> NaoqiLedsMock:
    m = NaoqiLedsMock()
    m.start()
    yield m
    m.stop()


def test_pepper_driver_publishes_the_colour_of_each_group(broker, naoqi: NaoqiLedsMock, closing) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "ferhal.drive", "pepper", "--url", naoqi.url,
                             "--broker", broker.url, "--fade", "0", "-q"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        bus = closing(ferhal.connect(broker.url, node="shown-test"))
        got, lock = _watch(bus)
        m = _show_until_shown(bus, "pepper", Expression.SURPRISE, got, lock)
        # docs/HARDWARE.md §3: Surprise is orange 0xFF8000, on the eyes and the shoulders
        assert m.colour_map == {"FaceLeds": 0xFF8000, "ChestLeds": 0xFF8000}
        assert m.commands == ("fadeRGB FaceLeds 0xFF8000 0", "fadeRGB ChestLeds 0xFF8000 0")
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and naoqi.colour("FaceLeds") != 0xFF8000:
            time.sleep(0.02)
        assert naoqi.colour("FaceLeds") == 0xFF8000 and naoqi.colour("ChestLeds") == 0xFF8000
    finally:
        _stop(proc)
