"""``ferhal demo`` as a user runs it: the whole scenario on one machine, no hardware."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

FERHAL = str(Path(sys.executable).with_name("ferhal"))


def test_demo_shows_happy_and_neutral_on_both_robots(tmp_path: Path) -> None:
    out = tmp_path / "out"
    r = subprocess.run([FERHAL, "demo", "--seconds", "10", "--out", str(out)], capture_output=True, text=True,
                       timeout=180)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    for robot in ("icub", "pepper"):
        shown = summary["robots"][robot]["shown"]
        assert "happy" in shown and "neutral" in shown, (robot, summary)
        assert summary["robots"][robot]["latency_ms"]["n"] >= 1
    for name in ("icub-happy.png", "icub-neutral.png", "pepper-happy.png", "pepper-neutral.png", "pepper.png"):
        assert (out / name).stat().st_size > 1000, name
    assert "summary after" in r.stdout


def test_demo_bad_options(tmp_path: Path) -> None:
    r = subprocess.run([FERHAL, "demo", "--seconds", "0"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "must be positive" in r.stderr
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = subprocess.run([FERHAL, "demo", "--out", str(blocker / "sub")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "cannot create --out" in r.stderr
