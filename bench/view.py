"""The live view: bus publish -> the page's DOM updated (measured inside the browser), its CPU per browser,
and the demo's end-to-end latency with and without a viewer.

Runs ``ferhal demo`` (30 fps camera, every node, both mock robots) and a separate ``ferhal view`` on its
broker; headless Chromium opens the page. A publisher sends a ``ferhal/shown/bench`` message every
50 ms with ``shown_at`` = the publish time; the page records ``Date.now() - shown_at`` right after it
has redrawn the robot (same clock, same machine). The view's CPU is read from /proc over a fixed
window with 0, 1 and 3 browsers. Then the demo runs twice more, with ``--view`` and a browser open and
without, and its own capture -> device latencies are compared. Run: ``python bench/view.py``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
# the browser flags and helpers of the tests (tests/view/conftest.py), loaded by path: one definition
_spec = importlib.util.spec_from_file_location("view_conftest", HERE.parent / "tests" / "view" / "conftest.py")
assert _spec is not None and _spec.loader is not None
_conf = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_conf)
CHROME_FLAGS, CHROMEDRIVER, CHROMIUM, read_url = _conf.CHROME_FLAGS, _conf.CHROMEDRIVER, _conf.CHROMIUM, _conf.read_url

GOAL_P50, GOAL_P99 = 50.0, 150.0  # issue 15: bus publish -> DOM, with the demo's 30 fps camera running


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[max(0, min(len(s) - 1, round(q / 100 * len(s) + 0.5) - 1))]


def browser(profile: Path):  # type: ignore[no-untyped-def]
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for f in CHROME_FLAGS:
        opts.add_argument(f)
    profile.mkdir(parents=True, exist_ok=True)
    opts.add_argument(f"--user-data-dir={profile}")
    return webdriver.Chrome(options=opts, service=Service(CHROMEDRIVER))


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_share(pid: int, seconds: float) -> float:
    """The process's CPU use over ``seconds`` as a percentage of one core."""
    c0, t0 = cpu_seconds(pid), time.monotonic()
    time.sleep(seconds)
    return 100 * (cpu_seconds(pid) - c0) / (time.monotonic() - t0)


def demo(ferhal: str, out: str, seconds: float, fps: float, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([ferhal, "demo", "--seconds", str(seconds), "--fps", str(fps), "--no-table",
                             "--out", out, *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def read_broker(proc: subprocess.Popen, timeout: float = 120) -> str:
    deadline = time.monotonic() + timeout
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("broker "):
            return line.split()[1].rstrip(";")
        if not line and proc.poll() is not None:
            break
    raise SystemExit("the demo did not print its broker URL")


def robot_latency(out: Path) -> dict[str, dict]:
    s = json.loads((out / "summary.json").read_text())
    return {name: r["latency_ms"] for name, r in s["robots"].items()}


def measure_view(args: argparse.Namespace, ferhal: str, tmpd: Path) -> None:
    """DOM latency in the browser and the view's CPU with 0, 1 and 3 browsers, on a running demo."""
    import ferhal as fh
    from ferhal.protocol import Expression, ExpressionMessage, now_us

    d = demo(ferhal, str(tmpd / "a"), args.samples * 0.05 + 6 * args.cpu_window + 60, args.fps)
    view = None
    browsers = []
    try:
        broker = read_broker(d)
        view = subprocess.Popen([ferhal, "view", "--broker", broker, "--port", "0"], stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        url = read_url(view, "ferhal view: serving", 30)
        time.sleep(8)  # the demo's nodes up, frames flowing
        cpu = {0: cpu_share(view.pid, args.cpu_window)}
        browsers.append(browser(tmpd / "p0"))
        browsers[0].get(url)
        time.sleep(3)
        cpu[1] = cpu_share(view.pid, args.cpu_window)
        browsers[0].save_screenshot(str(HERE.parent / "docs" / "view.png"))  # the README's picture
        bus = fh.connect(broker, node="bench-view")
        for i in range(args.samples):
            t = now_us()
            cats = (Expression.HAPPY, Expression.ANGER)
            bus.publish("ferhal/shown/bench", ExpressionMessage(
                source="bench", seq=i, stamp=t, category=cats[i % 2],
                commands=("L02", "R02", "M0B" if i % 2 == 0 else "M38", "S70"), shown_at=t))
            time.sleep(0.05)
        time.sleep(1)
        lat = [x["ms"] for x in browsers[0].execute_script("return window.ferhalView.latencies")
               if x["robot"] == "bench"]
        fps_text = browsers[0].find_element("id", "stats").text
        bus.close()
        for i in (1, 2):
            browsers.append(browser(tmpd / f"p{i}"))
            browsers[i].get(url)
        time.sleep(3)
        cpu[3] = cpu_share(view.pid, args.cpu_window)
    finally:
        for b in browsers:
            b.quit()
        if view is not None:
            view.terminate()
            view.wait(20)
        d.terminate()
        d.wait(60)
    print(f"\nbus publish -> DOM updated, in the browser, {len(lat)} of {args.samples} samples "
          f"(the demo at {args.fps:g} fps running; page: {fps_text.split(' · ')[0]}):")
    if lat:
        print(f"  p50 {statistics.median(lat):.1f} ms (goal <= {GOAL_P50:g}), p99 {pct(lat, 99):.1f} ms "
              f"(goal <= {GOAL_P99:g}), max {max(lat):.1f} ms")
    print("CPU of the `ferhal view` process (% of one core): " +
          ", ".join(f"{n} browser(s) {c:.1f} %" for n, c in cpu.items()) +
          f"; per browser about {(cpu[3] - cpu[0]) / 3:.1f} %")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=400, help="shown messages published for the DOM latency")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--cpu-window", type=float, default=10.0, help="seconds per CPU reading")
    ap.add_argument("--e2e-seconds", type=float, default=30.0)
    ap.add_argument("--e2e-only", action="store_true", help="only the demo's end-to-end runs")
    args = ap.parse_args()
    ferhal = str(Path(sys.executable).with_name("ferhal"))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores (shared), Python {platform.python_version()}, "
          f"load {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        # 1. DOM latency and CPU per browser, against a separate `ferhal view` on the running demo
        if not args.e2e_only:
            measure_view(args, ferhal, tmpd)
        # 2. the demo's own end-to-end latency, with a viewer open and without
        rows = {}
        runs = (("without a viewer", (), False), ("--view, no browser", ("--view", "--view-port", "0"), False),
                ("--view and a browser", ("--view", "--view-port", "0"), True))
        for label, extra, with_browser in runs:
            out = tmpd / label.replace(" ", "-")
            p = demo(ferhal, str(out), args.e2e_seconds, args.fps, *extra)
            b = None
            try:
                if extra:
                    url = read_url(p, "live view:", 120)
                    if with_browser:
                        b = browser(tmpd / "pe2e")
                        b.get(url)
                p.wait(args.e2e_seconds + 180)
            finally:
                if b is not None:
                    b.quit()
            rows[label] = robot_latency(out)
        print(f"\ndemo end to end (capture -> device, {args.e2e_seconds:g} s at {args.fps:g} fps each):")
        for label, robots in rows.items():
            print(f"  {label:<27} " + "; ".join(f"{r} p50 {v['p50']} ms p99 {v['p99']} ms (n={v['n']})"
                                                  for r, v in robots.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
