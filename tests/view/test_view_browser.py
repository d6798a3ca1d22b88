"""The live page in headless Chromium: robots drawn from what their drivers report, checked against the mocks."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import ferhal
from ferhal.firmware_mocks.icub_face import IcubFaceMock
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock
from ferhal.protocol import Expression, ExpressionMessage, now_us

from .conftest import stop

ICUB_CODES_JS = """
const out = {};
for (const p of ["L", "R", "M"]) {
  let c = 0;
  for (const s of document.querySelectorAll(`#robot-icub .seg.lit[data-part="${p}"]`)) c |= +s.dataset.bit;
  out[p] = c;
}
const lid = document.querySelector('#robot-icub .lid');
out.lid = lid ? +lid.getAttribute('height') : null;
return out;
"""
PEPPER_JS = """
const out = {};
for (const e of document.querySelectorAll('#robot-pepper .led')) out[e.dataset.group] = e.getAttribute('fill');
return out;
"""


@pytest.fixture
def rig(mosquitto_with, tmp_path: Path, view):
    """A broker, both robots' drivers on their mocks, and `ferhal view`: (bus, icub mock, pepper mock, URL)."""
    broker = mosquitto_with("")
    icub = IcubFaceMock(link=tmp_path / "tty").start()
    pepper = NaoqiLedsMock()
    pepper.start()
    drivers = [
        subprocess.Popen([sys.executable, "-m", "ferhal.drive", "icub", "--port", str(tmp_path / "tty"),
                          "--broker", broker.url, "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        subprocess.Popen([sys.executable, "-m", "ferhal.drive", "pepper", "--url", pepper.url, "--fade", "0",
                          "--broker", broker.url, "-q"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    ]
    _proc, url = view("--broker", broker.url)
    bus = ferhal.connect(broker.url, node="view-test")
    try:
        yield bus, icub, pepper, url
    finally:
        bus.close()
        for d in drivers:
            stop(d)
        pepper.stop()
        icub.close()


def _publish_until(bus, robot: str, category: Expression, done, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    seq = 0
    while time.monotonic() < deadline:
        bus.publish(f"ferhal/expressions/{robot}",
                    ExpressionMessage(category=category, source="esr9", seq=seq, stamp=now_us()))
        seq += 1
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            if done():
                return
            time.sleep(0.02)
    raise AssertionError(f"{robot} never showed {category.name}")


def _pixels_near(png: bytes, bgr: tuple[int, int, int], tol: int = 40) -> int:
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return int(np.all(np.abs(img.astype(int) - np.array(bgr)) <= tol, axis=2).sum())


def test_robots_are_drawn_as_the_mocks_show_them(rig, browser, poll, tmp_path: Path) -> None:
    bus, icub, pepper, url = rig
    browser.get(url)
    _publish_until(bus, "icub", Expression.HAPPY, lambda: icub.state.codes == {"L": 2, "R": 2, "M": 0x0B, "S": 0x70})
    _publish_until(bus, "pepper", Expression.SURPRISE, lambda: pepper.colour("FaceLeds") == 0xFF8000)
    want = {k: v for k, v in icub.state.codes.items() if k != "S"}
    poll(lambda: {k: v for k, v in browser.execute_script(ICUB_CODES_JS).items() if k != "lid"} == want, 10,
         "the iCub drawing shows the board's L/R/M codes")
    assert browser.execute_script(ICUB_CODES_JS)["lid"] == 0  # S70: eyelids fully open, no lid drawn
    colours = {g: f"#{pepper.colour(g):06x}" for g in ("FaceLeds", "ChestLeds")}
    assert colours == {"FaceLeds": "#ff8000", "ChestLeds": "#ff8000"}
    poll(lambda: browser.execute_script(PEPPER_JS) == colours, 10, "the Pepper drawing shows the mock's colours")
    # the screenshot shows them too: lit red segments on the iCub, orange LEDs on the Pepper
    browser.save_screenshot(str(tmp_path / "page.png"))
    icub_png = browser.find_element("id", "robot-icub").screenshot_as_png
    pepper_png = browser.find_element("id", "robot-pepper").screenshot_as_png
    assert _pixels_near(icub_png, (0x30, 0x30, 0xFF)) > 200
    assert _pixels_near(pepper_png, (0x00, 0x80, 0xFF)) > 200
    assert _pixels_near(pepper_png, (0xFF, 0x00, 0xFF)) == 0  # no magenta (disgust) anywhere

    # a published expression changes the drawing within the test deadline (1 s; the 200 ms goal is in bench/)
    t0 = time.monotonic()
    bus.publish("ferhal/expressions/icub", ExpressionMessage(category=Expression.ANGER, source="esr9", stamp=now_us()))
    poll(lambda: browser.execute_script(ICUB_CODES_JS)["M"] == 0x38, 10, "anger's mouth (M38) drawn", step=0.01)
    assert time.monotonic() - t0 < 1.0
    got = browser.execute_script(ICUB_CODES_JS)
    assert (got["L"], got["R"], got["M"]) == (0x01, 0x01, 0x38) == (icub.state.left, icub.state.right, icub.state.mouth)
    card = browser.find_element("id", "robot-icub")
    assert card.get_attribute("data-category") == "anger"
    assert "L01 R01 M38 S70" in card.find_element("class name", "codes").text
