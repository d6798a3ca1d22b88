"""`ferhal demo --view`: the demo's own page shows the camera with the face box, the robots and every node."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import ferhal
from ferhal.protocol import StatusMessage

from .conftest import read_url, stop

PAGE_JS = """
const cam = document.querySelector('.camera');
const img = cam && cam.querySelector('img');
const rect = cam && cam.querySelector('.face-box');
return {
  image: img ? img.src.slice(0, 22) : '', natural: img ? img.naturalWidth : 0,
  box: cam ? cam.dataset.box : '', visible: rect ? rect.getAttribute('visibility') : '',
  smoothed: cam ? cam.querySelector('.label').dataset.smoothed : '',
  robots: [...document.querySelectorAll('.robot')].map(r => r.dataset.robot).sort(),
  nodes: [...document.querySelectorAll('#nodes tbody tr')].map(r => r.dataset.node).sort(),
  points: +(document.getElementById('timeline').dataset.points || 0),
  stats: document.getElementById('stats').textContent,
};
"""


def test_demo_view_shows_camera_box_robots_and_every_node(browser, poll, tmp_path: Path) -> None:
    proc = subprocess.Popen([sys.executable, "-m", "ferhal.cli", "demo", "--view", "--view-port", "0",
                             "--seconds", "120", "--no-table", "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url = read_url(proc, "live view:", 120)
        broker = read_broker(proc)
        browser.get(url)
        page = poll(lambda: (p := browser.execute_script(PAGE_JS))["box"] and p["natural"] > 0 and p, 60,
                    "a camera frame with a face box")
        assert page["image"].startswith("data:image/")
        assert page["visible"] == "visible"
        x, y, w, h = (float(v) for v in page["box"].split(","))
        assert 0 <= x < 1 and 0 <= y < 1 and 0 < w <= 1 and 0 < h <= 1
        assert page["smoothed"] in ("neutral", "happy", "sad", "surprise", "fear", "disgust", "anger", "contempt")
        poll(lambda: browser.execute_script(PAGE_JS)["robots"] == ["icub", "pepper"], 60, "both robots drawn")
        # every node with a retained status on the bus is in the table
        bus = ferhal.connect(broker, node="demo-view-test")
        nodes: set[str] = set()
        lock = threading.Lock()

        def on(topic: str, m: object) -> None:
            if isinstance(m, StatusMessage):
                with lock:
                    nodes.add(topic.split("/", 2)[2])

        try:
            bus.subscribe("ferhal/status/#", on)
            poll(lambda: len(nodes) >= 6, 30, "the demo's node statuses")
            with lock:
                want = sorted(nodes)
            poll(lambda: set(want) <= set(browser.execute_script(PAGE_JS)["nodes"]), 20,
                 f"every node {want} in the table")
        finally:
            bus.close()
        page = poll(lambda: (p := browser.execute_script(PAGE_JS))["points"] > 0 and p, 10, "timeline points")
        assert "fps" in page["stats"] and "capture→robot" in page["stats"], page
        browser.save_screenshot(str(tmp_path / "demo-view.png"))
    finally:
        stop(proc, 60)


def read_broker(proc: subprocess.Popen) -> str:
    """The demo prints `broker mqtt://...; ...` before the view's URL? No: after it; read on until found."""
    assert proc.stdout is not None
    for _ in range(50):
        line = proc.stdout.readline()
        if line.startswith("broker "):
            return line.split()[1].rstrip(";")
    raise AssertionError("the demo did not print its broker URL")
