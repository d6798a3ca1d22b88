"""The lab example across five network-namespace hosts: capture -> iCub latency against one host, and recovery times.

Uses the multi-host test harness (tests/system/netns.py, multihost.py; root needed). Two labs in the
same run: the five machines each in its own namespace on a bridge, and the same five nodes all in one
namespace (the one-host peer; namespaces share the kernel, so the difference is the veth/bridge hops
and nothing of a real network). Latency: a decision's capture stamp to the iCub mock's face changing.
Recovery, over ``--reps`` repetitions: pc-icub's link cut for 5 s while the face changes, then the time
from the link returning to the iCub showing the current face; and pc-icub rebooted (every process
SIGKILLed, then started again) to the iCub showing the face chosen meanwhile.
Run: ``sudo .venv/bin/python bench/multihost.py [--reps 10] [--seconds 30]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "system"))

from multihost import HAPPY_MOUTH, HOSTS, NEUTRAL_MOUTH, LabRun, poll  # noqa: E402
from netns import Lab, can_make_namespaces, sweep_stale  # noqa: E402

MOUTH = {HAPPY_MOUTH: "happy", NEUTRAL_MOUTH: "neutral"}


class Changes:
    """The wall-clock times (µs) at which the iCub mock's mouth changed, and to what."""

    def __init__(self) -> None:
        self.events: list[tuple[int, int]] = []
        self._last: int | None = None

    def __call__(self, mock: Any) -> None:
        mouth = mock.state.mouth
        if mouth != self._last:
            self._last = mouth
            self.events.append((time.time_ns() // 1000, mouth))


def _latencies(run: LabRun, changes: Changes, since_us: int) -> list[float]:
    """ms from each iCub decision's capture stamp to the mock showing it."""
    decisions = [m for m in run.obs.read() if m.get("topic") == "ferhal/expressions/icub" and not m.get("retained")]
    out = []
    for when, mouth in changes.events:
        if when < since_us or mouth not in MOUTH:
            continue
        best = [d["stamp"] for d in decisions if d.get("category") == MOUTH[mouth] and d["stamp"] <= when]
        if best:
            out.append((when - max(best)) / 1000)
    return out


def _flip(run: LabRun, face: str, timeout: float = 30) -> None:
    run.show(face)
    poll(lambda: run.icub.state.mouth == (HAPPY_MOUTH if face == "happy" else NEUTRAL_MOUTH), timeout, face, 0.02)


def _lab(folder: Path, scenes: dict[str, Path], one_host: bool) -> tuple[Lab, LabRun, Changes]:
    if one_host:
        net = Lab({"one": HOSTS["pc-a"]}, name="one")
        host_of = {h: "one" for h in HOSTS}
    else:
        net = Lab(HOSTS, name="five")
        host_of = None
    net.create()
    changes = Changes()
    folder.mkdir()
    run = LabRun(net, folder, scenes, host_of=host_of, on_change=changes)
    run.start()
    _flip(run, "happy", 120)
    return net, run, changes


def _measure_latency(run: LabRun, changes: Changes, seconds: float) -> list[float]:
    since = time.time_ns() // 1000
    end = time.monotonic() + seconds
    face = "neutral"
    while time.monotonic() < end:
        _flip(run, face)
        time.sleep(1.0)
        face = "happy" if face == "neutral" else "neutral"
    return _latencies(run, changes, since)


def _link_recovery(run: LabRun, reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        _flip(run, "happy")
        run.lab.link("pc-icub", up=False)
        run.show("neutral")
        time.sleep(5.0)
        run.lab.link("pc-icub", up=True)
        out.append(poll(lambda: run.icub.state.mouth == NEUTRAL_MOUTH, 60, "recovery", 0.01))
    return out


def _reboot_recovery(run: LabRun, reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        _flip(run, "neutral")
        run.kill_host("pc-icub")
        poll(lambda: not run.icub.host_open, 15, "pty released", 0.02)
        run.show("happy")
        poll(lambda: (run.obs.latest("ferhal/expressions/pepper") or {}).get("category") == "happy", 30, "others")
        run.start_node("pc-icub")
        out.append(poll(lambda: run.icub.state.mouth == HAPPY_MOUTH, 90, "rejoin", 0.01))
    return out


def _p(values: list[float], what: str, unit: str = "s") -> str:
    if not values:
        return f"{what}: no samples"
    v = sorted(values)
    return (f"{what}: n={len(v)} p50 {statistics.median(v):.2f} {unit}, worst {v[-1]:.2f} {unit}"
            + (f", best {v[0]:.2f} {unit}" if len(v) > 1 else ""))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=10, help="repetitions of each fault (default 10)")
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds of face changes for the latency (default 30)")
    args = ap.parse_args()
    why = can_make_namespaces()
    if why:
        print(f"bench/multihost.py: {why}", file=sys.stderr)
        return 2
    sweep_stale()
    from ferhal.demo import prepare_scenes

    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        prepare_scenes(base / "scenes", fps=1, hold=1.0)
        scenes = {"happy": base / "scenes" / "0000.png", "neutral": base / "scenes" / "0001.png"}
        lines = []
        for one_host in (True, False):
            net, run, changes = _lab(base / ("one" if one_host else "five"), scenes, one_host)
            try:
                lat = _measure_latency(run, changes, args.seconds)
                label = "one host (all nodes in one namespace)" if one_host else "five hosts (namespaces + bridge)"
                lines.append(_p(lat, f"capture -> iCub face, {label}", "ms"))
                if not one_host:
                    link = _link_recovery(run, args.reps)
                    lines.append(_p(link, "link down 5 s -> iCub current face after it returns"))
                    reboot = _reboot_recovery(run, args.reps)
                    lines.append(_p(reboot, "pc-icub rebooted -> iCub current face after start"))
            finally:
                run.stop()
                net.destroy()
        for line in lines:
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
