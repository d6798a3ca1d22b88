"""End-to-end latency: a frame's capture stamp to the last iCub byte on the pty and to the fadeRGB call.

Runs ``ferhal demo`` (every node of the reference scenario with its own processes: broker, camera,
forward, FER runner, mirrored managers, both drivers; the face-board and NAOqi mocks) at 30 fps
with 320×240 frames, the bundled photographs alternating every ``--hold`` seconds so the
expression keeps changing, and reads the latencies the demo measured at the devices. Prints
p50/p99 against the goals (p50 ≤ 12 ms, p99 ≤ 30 ms; earlier 25 / 60 ms) and the model's own share (capture to the
FER output on the bus). Run: ``python bench/e2e.py [--seconds 40]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

GOAL_P50, GOAL_P99 = 12.0, 30.0  # issue 20 (capture -> last iCub byte); issue 2's were 25 / 60 ms


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--hold", type=float, default=0.5, help="seconds per photo (a change every hold)")
    args = ap.parse_args()
    ferhal = str(Path(sys.executable).with_name("ferhal"))
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [ferhal, "demo", "--seconds", str(args.seconds), "--fps", str(args.fps), "--camera-size", args.size,
               "--hold", str(args.hold), "--out", tmp, "-q"]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=args.seconds + 180)
        if r.returncode != 0:
            print(r.stdout, r.stderr, file=sys.stderr)
            return 1
        s = json.loads((Path(tmp) / "summary.json").read_text())
    print(f"machine: {platform.machine()}, Python {platform.python_version()}; "
          f"{args.fps:g} fps {args.size}, a change every {args.hold:g} s, {s['seconds']} s")
    print(f"{'path':<34} {'n':>4} {'p50 ms':>8} {'p99 ms':>8} {'p50/goal':>9} {'p99/goal':>9}")
    for robot, what in (("icub", "capture -> last iCub byte"), ("pepper", "capture -> fadeRGB call")):
        lat = s["robots"][robot]["latency_ms"]
        if not lat["n"]:
            print(f"{what:<34} no changes measured")
            continue
        print(f"{what:<34} {lat['n']:>4} {lat['p50']:>8.1f} {lat['p99']:>8.1f} "
              f"{lat['p50'] / GOAL_P50:>8.2f}x {lat['p99'] / GOAL_P99:>8.2f}x")
    m = s["model_latency_ms"]
    print(f"{'capture -> FER output on the bus':<34} {m['n']:>4} {m['p50']:>8.1f} {m['p99']:>8.1f}")
    print(f"decisions sent: icub {s['robots']['icub']['decisions']}, pepper {s['robots']['pepper']['decisions']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
