"""The ALLeds mock on its own, driven by a bare libqi client: overloads, fades in time, errors, restarts."""

from __future__ import annotations

import os
import selectors
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import qi

from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock

from .conftest import wait_until


@pytest.fixture
def leds(mock: NaoqiLedsMock):
    s = qi.Session()
    s.connect(mock.url)
    try:
        yield s.service("ALLeds")
    finally:
        s.close()


def test_groups_and_leds(leds) -> None:
    groups = set(leds.listGroups())
    assert {"FaceLeds", "LeftFaceLeds", "RightFaceLeds", "ChestLeds", "EarLeds", "AllLeds"} <= groups
    names = leds.listLEDs()
    eye = [n for n in names if n.startswith("Face/Led/")]
    assert len(eye) == 2 * 8 * 3  # 8 RGB LEDs per eye, 3 channels each
    assert "Face/Led/Red/Left/0Deg/Actuator/Value" in eye
    assert len([n for n in names if n.startswith("ChestBoard/Led/")]) == 3
    assert len([n for n in names if n.startswith("Ears/Led/")]) == 20


def test_three_fade_rgb_forms(mock: NaoqiLedsMock, leds) -> None:
    leds.fadeRGB("LeftFaceLeds", 0x00FF00, 0.0)
    leds.fadeRGB("RightFaceLeds", "magenta", 0.0)
    leds.fadeRGB("ChestLeds", 1.0, 0.5, 0.0, 0.0)
    assert mock.colour("LeftFaceLeds") == 0x00FF00
    assert mock.colour("RightFaceLeds") == 0xFF00FF
    assert mock.colour("ChestLeds") == 0xFF8000
    assert [c.method for c in mock.calls[-3:]] == ["fadeRGB"] * 3
    assert mock.calls[-2].args == ("RightFaceLeds", "magenta", 0.0)


def test_fade_is_interpolated_in_time(mock: NaoqiLedsMock, leds) -> None:
    leds.fadeRGB("FaceLeds", 0x000000, 0.0)
    fut = leds.fadeRGB("FaceLeds", 0xFF8040, 2.0, _async=True)
    assert wait_until(lambda: mock.calls[-1].args[1:2] == (0xFF8040,))
    start = mock.calls[-1].mono
    assert mock.colour("FaceLeds", at=start) == 0x000000
    assert mock.colour("FaceLeds", at=start + 1.0) == 0x804020
    assert mock.colour("FaceLeds", at=start + 2.0) == 0xFF8040
    assert mock.colour("FaceLeds", at=start + 50.0) == 0xFF8040
    assert mock.settles_at("FaceLeds") == pytest.approx(start + 2.0, abs=1e-3)
    fut.wait(5000)
    assert fut.isFinished() and not fut.hasError()
    assert mock.colour("FaceLeds") == 0xFF8040  # after the duration: the target


def test_fade_list_rgb(mock: NaoqiLedsMock, leds) -> None:
    leds.fadeRGB("ChestLeds", 0x000000, 0.0)
    leds.fadeListRGB("ChestLeds", [0xFF0000, 0x0000FF], [1.0, 3.0], _async=True)
    assert wait_until(lambda: mock.calls[-1].method == "fadeListRGB")
    t0 = mock.calls[-1].mono
    assert mock.colour("ChestLeds", at=t0 + 0.5) == 0x800000
    assert mock.colour("ChestLeds", at=t0 + 1.0) == 0xFF0000
    assert mock.colour("ChestLeds", at=t0 + 2.0) == 0x800080
    assert mock.colour("ChestLeds", at=t0 + 3.0) == 0x0000FF
    with pytest.raises(RuntimeError, match="same, non-zero length"):
        leds.fadeListRGB("ChestLeds", [0xFF0000], [1.0, 2.0])


def test_intensity_reset_and_ears(mock: NaoqiLedsMock, leds) -> None:
    leds.setIntensity("RightEarLeds", 0.25)
    assert set(mock.colours("RightEarLeds").values()) == {64}
    assert leds.getIntensity("RightEarLeds") == pytest.approx(0.25, abs=1e-6)
    leds.fadeRGB("EarLeds", 0xFFFF00, 0.0)  # blue-only: yellow has no blue
    assert mock.colour("EarLeds") == 0
    leds.fadeRGB("AllLeds", 0x00FF00, 0.0)
    assert mock.colour("FaceLeds") == 0x00FF00
    leds.reset("AllLeds")
    assert mock.colour("FaceLeds") == 0xFFFFFF
    assert mock.colour("EarLeds") == 0xFF
    with pytest.raises(RuntimeError, match="out of range"):
        leds.setIntensity("FaceLeds", 1.5)


@pytest.mark.parametrize(
    ("call", "words"),
    [
        (("fadeRGB", "NoSuchLeds", 0xFF0000, 0.1), "NoSuchLeds"),
        (("fadeRGB", "FaceLeds", "pink", 0.1), "unknown colour name 'pink'"),
        (("fadeRGB", "FaceLeds", 2.0, 0.0, 0.0, 0.1), "out of range"),
        (("fadeRGB", "FaceLeds", 0xFF0000, -1.0), "duration"),
        (("setIntensity", "NoSuchLeds", 0.5), "NoSuchLeds"),
        (("reset", "NoSuchLeds"), "NoSuchLeds"),
    ],
)
def test_unknown_names_and_bad_values_are_refused(mock: NaoqiLedsMock, leds, call, words) -> None:
    before = mock.colours("AllLeds")
    with pytest.raises(RuntimeError, match=words):
        getattr(leds, call[0])(*call[1:])
    assert mock.calls[-1].error is not None and words.split("'")[0] in mock.calls[-1].error
    assert mock.colours("AllLeds") == before


def test_restart_on_the_same_port_resets_the_leds(mock: NaoqiLedsMock) -> None:
    url = mock.url
    s = qi.Session()
    s.connect(url)
    s.service("ALLeds").fadeRGB("FaceLeds", 0x0000FF, 0.0)
    assert mock.colour("FaceLeds") == 0x0000FF
    mock.stop()
    assert wait_until(lambda: not s.isConnected())
    assert mock.restart() == url
    s.close()
    s2 = qi.Session()
    s2.connect(url)
    try:
        assert s2.service("ALLeds").getIntensity("ChestLeds") == pytest.approx(1.0)
        assert mock.colour("FaceLeds") == 0xFFFFFF
    finally:
        s2.close()


def test_render_shows_eyes_and_shoulders(mock: NaoqiLedsMock, leds, tmp_path: Path) -> None:
    leds.fadeRGB("FaceLeds", 0xFF0000, 0.0)
    leds.fadeRGB("ChestLeds", 0x00FF00, 0.0)
    img = mock.render()
    red = np.all(img == (0, 0, 255), axis=2).sum()
    green = np.all(img == (0, 255, 0), axis=2).sum()
    assert red > 16 * 100  # 16 eye dots of radius 9
    assert green > 2 * 2000  # two shoulder ellipses
    leds.fadeRGB("LeftFaceLeds", 0x0000FF, 0.0)
    img2 = mock.render()
    assert np.all(img2 == (0, 0, 255), axis=2).sum() == pytest.approx(red / 2, rel=0.1)
    out = mock.save_png(tmp_path / "p.png")
    assert cv2.imread(str(out)).shape == img2.shape


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "ferhal.firmware_mocks.cli", "pepper", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_cli_prints_url_draws_png_and_stops_on_sigterm(tmp_path: Path) -> None:
    proc = _spawn("--png-dir", str(tmp_path), "-q")
    try:
        with selectors.DefaultSelector() as sel:  # a deadline, not a blocking read that could hang the suite
            sel.register(proc.stdout, selectors.EVENT_READ)
            assert sel.select(20), "ferhal-mock pepper printed no URL within 20 s"
        url = proc.stdout.readline().strip()
        assert url.startswith("tcp://127.0.0.1:")
        s = qi.Session()
        s.connect(url)
        s.service("ALLeds").fadeRGB("FaceLeds", 0x00FF00, 0.1)
        s.close()
        png = tmp_path / "pepper.png"

        def green_eyes() -> bool:
            img = cv2.imread(str(png)) if png.exists() else None
            return img is not None and np.all(img == (0, 255, 0), axis=2).sum() > 16 * 100

        assert wait_until(green_eyes)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_cli_busy_port_is_a_one_line_error(mock: NaoqiLedsMock) -> None:
    proc = _spawn("--port", str(mock.port))
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 1
    assert err.strip().count("\n") == 0 and "cannot listen" in err


def test_mock_imports_no_driver_code() -> None:
    env = dict(os.environ)
    code = (
        "import sys; import ferhal.firmware_mocks.naoqi_leds as m; m.NaoqiLedsMock().start();"
        "print(any(k.startswith('ferhal.drivers.') for k in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert out.stdout.strip() == "False", out.stderr
