"""``ferhal demo --record`` keeps its session; ``ferhal info`` and ``ferhal report`` read it."""

from __future__ import annotations

import json
from pathlib import Path

import cv2


def test_demo_record_then_info_and_report(run_ferhal, tmp_path: Path) -> None:
    out = tmp_path / "demo"
    r = run_ferhal("demo", "--seconds", "10", "--record", "--out", str(out), "--no-table", timeout=180)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    session = out / "session.mcap"
    assert f"session recorded in {session}" in r.stdout and "none dropped" in r.stdout

    r = run_ferhal("info", str(session), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["complete"] and info["dropped"] == 0 and info["compression"] == ["zstd"]
    topics = info["topics"]
    for t in ("ferhal/frames/webcam", "ferhal/expressions/esr9", "ferhal/expressions/icub",
              "ferhal/expressions/pepper"):
        assert topics[t]["messages"] >= 1 and topics[t]["encoding"] == "cbor", t
    assert topics["ferhal/frames/webcam"]["messages"] >= 30  # 10 fps for 10 s

    r = run_ferhal("report", str(session), "-o", str(tmp_path / "report"))
    assert r.returncode == 0, r.stderr
    page = (tmp_path / "report" / "index.html").read_text()
    for name in ("timeline.png", "latency.png", "fps.png"):
        img = cv2.imread(str(tmp_path / "report" / name))
        assert img is not None and img.shape[1] == 1000, name
        assert f'src="{name}"' in page
    # the table of changes names what the model saw in the bundled photographs: happy and neutral
    row = next(line for line in page.split("<tr>") if "ferhal/expressions/icub" in line)
    assert "happy" in row and "neutral" in row
    assert "ferhal/frames/webcam" in page
