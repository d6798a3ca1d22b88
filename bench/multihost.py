"""The lab example across five network-namespace hosts: capture -> iCub latency against one host, and recovery times.

Uses the multi-host test harness (tests/system/netns.py, multihost.py; root needed). Two labs in the
same run: the five machines each in its own namespace on a bridge, and the same five nodes all in one
namespace (the one-host peer; namespaces share the kernel, so the difference is the veth/bridge hops
and nothing of a real network). Latency: a decision's capture stamp to the iCub mock's face changing.
Recovery of each fault of tests/system/test_multihost.py, over ``--reps`` repetitions (``--fault``
picks some; all by default):

- ``link``: pc-icub's link cut for 5 s while the face changes; the link's return -> the iCub current.
- ``reboot``: pc-icub's processes all SIGKILLed, the face changed, ``ferhal run`` started again -> the
  iCub current.
- ``broker``: pc-a (the broker host, with persistence) SIGKILLed, the face changed while it is down;
  its ``ferhal run --node pc-a`` start -> its broker answering, -> the iCub current, and -> every node's
  retained status online again in a status stamped after the restart (read over fresh connections by
  bench/status_poll.py on host ``obs``, as ``ferhal status`` would).
- ``fer``: s-1 (the FER host) SIGKILLed; the kill -> its status offline via its will (s-1 and its
  ``s-1-fer1``, as the observer hears them); the robots must keep the last decided face (no model output
  reaches the smoothing filter) while the camera shows another for ``--hold`` s; then s-1's start -> the
  iCub current.
- ``camera``: pc-a, pc-webcam and pc-pepper restarted with ``--set cam_source=`` the other camera (the
  webcam sees a happy face, Pepper's camera a neutral one); pc-a's start -> the iCub showing what the
  new camera sees.

Run: ``sudo .venv/bin/python bench/multihost.py [--reps 10] [--seconds 30] [--fault broker --fault fer]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "system"))

from multihost import BROKER, HAPPY_MOUTH, HOSTS, NEUTRAL_MOUTH, NODES, OFFLINE, LabRun, poll  # noqa: E402
from netns import Lab, can_make_namespaces, sweep_stale  # noqa: E402

MOUTH = {HAPPY_MOUTH: "happy", NEUTRAL_MOUTH: "neutral"}
FACE_MOUTH = {face: mouth for mouth, face in MOUTH.items()}
OTHER = {"happy": "neutral", "neutral": "happy"}
#: the fault measures, in the order they run (the camera switch last: it leaves the lab on another camera)
FAULTS = ("link", "reboot", "broker", "fer", "camera")
#: what Pepper's camera folder shows (tests/system/multihost.py puts the neutral photo there), and the webcam's
CAMERA_FACE = {"pepper": "neutral", "webcam": "happy"}
ROBOT_TOPICS = ("ferhal/expressions/icub", "ferhal/expressions/pepper")
STATUS_POLL = Path(__file__).resolve().parent / "status_poll.py"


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


class StatusPoll:
    """bench/status_poll.py on host ``obs``: the retained statuses, read over a fresh connection each time."""

    def __init__(self, run: LabRun, seconds: float) -> None:
        self.path = run.folder / "status-poll.log"
        log = open(self.path, "ab")
        argv = [sys.executable, str(STATUS_POLL), f"--broker={BROKER}", f"--seconds={seconds:g}"]
        self.proc = subprocess.Popen(run.lab.cmd(run.host_of.get("obs", "obs"), argv), stdout=log,
                                     stderr=subprocess.DEVNULL)
        log.close()

    def reads(self) -> list[dict[str, Any]]:
        out = []
        for line in self.path.read_text(errors="replace").splitlines():
            try:
                out.append(json.loads(line))
            except ValueError:
                continue
        return out

    def all_online(self, since: float, nodes: tuple[str, ...] = NODES) -> float | None:
        """Wall-clock time of the first read after ``since`` with every one of ``nodes`` online in a status stamped
        after ``since`` (so not the one restored from before the crash), or None."""
        for r in self.reads():
            states = r.get("states")
            if r["t"] >= since and states is not None and all(
                    (states.get(n) or [None])[0] == "online" and states[n][1] >= since * 1e6 for n in nodes):
                return float(r["t"])
        return None

    def first_answer(self, since: float) -> float | None:
        """Wall-clock time of the first read after ``since`` that the broker answered (it accepts again), or None."""
        for r in self.reads():
            if r["t"] >= since and "states" in r:
                return float(r["t"])
        return None

    def saw_offline(self, since: float, until: float, nodes: tuple[str, ...] = NODES) -> bool:
        """Whether a read between ``since`` and ``until`` found one of ``nodes`` offline (a restored will)."""
        return any(since <= r["t"] < until and OFFLINE in {((r.get("states") or {}).get(n) or [None])[0] for n in nodes}
                   for r in self.reads())

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)


def _current_face(run: LabRun) -> str:
    return MOUTH.get(run.icub.state.mouth, "neutral")


def _broker_recovery(run: LabRun, reps: int) -> tuple[list[float], list[float], list[float], int, int]:
    """pc-a SIGKILLed, the face changed while it is down, started again: -> iCub current, -> all statuses online.

    Also counts the repetitions where the iCub still showed the old face at the restart (it must: no frame is
    routed to the model without pc-a) and those where a read after the restart found a node offline (the wills
    the broker stored for the connections its crash cut, published on its start). "Online" counts only statuses
    stamped after the restart, so a status restored from before the crash never does.
    """
    face_s, online_s, up_s, stale_face, wills = [], [], [], 0, 0
    statuses = StatusPoll(run, seconds=reps * 240 + 60)
    try:
        for _ in range(reps):
            before = _current_face(run)
            _flip(run, before)
            run.kill_host("pc-a")
            run.show(OTHER[before])  # the face changes while the broker is down
            time.sleep(1.0)
            stale_face += run.icub.state.mouth == FACE_MOUTH[before]
            t0 = time.time()
            run.start_node("pc-a")
            face_s.append(poll(lambda b=before: run.icub.state.mouth == FACE_MOUTH[OTHER[b]], 120,
                               "the iCub current after the broker restart", 0.01))
            poll(lambda t=t0: statuses.all_online(t) is not None, 60, "every node's retained status online", 0.1)
            online = statuses.all_online(t0) or t0
            online_s.append(online - t0)
            up_s.append((statuses.first_answer(t0) or online) - t0)
            wills += statuses.saw_offline(t0, online)
    finally:
        statuses.stop()
    return face_s, online_s, up_s, stale_face, wills


def _fer_recovery(run: LabRun, reps: int, hold: float) -> tuple[list[float], list[float], list[float], int]:
    """s-1 SIGKILLed: -> its will (node and FER component offline); robots hold their face; s-1 started -> current.

    Returns the seconds to s-1's offline status, to s-1-fer1's, from s-1's start to the iCub current, and how
    many repetitions saw a robot change its face while no model ran (the smoothing rules say none may).
    """
    node_s, fer_s, back_s, moved = [], [], [], 0
    for _ in range(reps):
        before = _current_face(run)
        _flip(run, before)
        poll(lambda: (run.statuses().get("s-1-fer1") or {}).get("state") == "online", 60, "s-1-fer1 online")
        t_rep = time.monotonic()
        poll(lambda t=t_rep: run.obs.since(t) != [], 30, "the observer to hear the bus (a heartbeat)", 0.05)
        t0 = time.monotonic()
        run.kill_host("s-1")

        def offline_at(topic: str, t0: float = t0) -> float | None:
            found = [m["t"] for m in run.obs.read() if m.get("topic") == topic and m["t"] >= t0
                     and m.get("state") == OFFLINE]
            return found[0] if found else None

        poll(lambda: offline_at("ferhal/status/s-1") is not None and offline_at("ferhal/status/s-1-fer1")
             is not None, 30, "s-1's will (its status offline)", 0.005)
        node_s.append((offline_at("ferhal/status/s-1") or t0) - t0)
        fer_s.append((offline_at("ferhal/status/s-1-fer1") or t0) - t0)
        t_show = time.monotonic()
        run.show(OTHER[before])
        time.sleep(hold)
        decided = [m for m in run.obs.since(t_show) if m.get("topic") in ROBOT_TOPICS and not m.get("retained")
                   and m.get("category") != before]
        if run.icub.state.mouth != FACE_MOUTH[before] or decided:
            moved += 1
        run.start_node("s-1")
        back_s.append(poll(lambda b=before: run.icub.state.mouth == FACE_MOUTH[OTHER[b]], 180,
                           "the iCub current once s-1 is back", 0.01))
    return node_s, fer_s, back_s, moved


def _camera_switch(run: LabRun, reps: int) -> tuple[list[float], list[float]]:
    """The camera hosts and pc-a restarted with the other ``cam_source``: pc-a's start -> the iCub shows the new
    camera's face, and -> the broker accepting (seen from ``obs``; the camera hosts are started then)."""
    out, up = [], []
    for _ in range(reps):
        run.show(CAMERA_FACE["webcam"])  # the webcam sees a happy face again when it becomes the camera
        poll(lambda: run.icub.state.mouth == FACE_MOUTH[CAMERA_FACE[run.cam_source]], 60,
             f"the iCub to show what the {run.cam_source} camera sees", 0.02)
        run.cam_source = "pepper" if run.cam_source == "webcam" else "webcam"
        for node in ("pc-webcam", "pc-pepper", "pc-a"):
            run.procs[node].terminate()
            run.procs[node].wait(timeout=30)
        start = time.monotonic()
        run.start_node("pc-a")
        up.append(poll(run.broker_up, 30, "the broker on pc-a", step=0.1))
        run.start_node("pc-webcam")
        run.start_node("pc-pepper")
        poll(lambda: run.icub.state.mouth == FACE_MOUTH[CAMERA_FACE[run.cam_source]], 120,
             f"the iCub to show what the {run.cam_source} camera sees", 0.01)
        out.append(time.monotonic() - start)
    return out, up


def _p(values: list[float], what: str, unit: str = "s") -> str:
    if not values:
        return f"{what}: no samples"
    v = sorted(values)
    return (f"{what}: n={len(v)} p50 {statistics.median(v):.2f} {unit}, worst {v[-1]:.2f} {unit}"
            + (f", best {v[0]:.2f} {unit}" if len(v) > 1 else ""))


def _reps_of(args: argparse.Namespace) -> dict[str, int]:
    """``--reps`` for every fault, except those given by ``--reps-of FAULT=N``."""
    out = dict.fromkeys(FAULTS, args.reps)
    for item in args.reps_of:
        name, _, n = item.partition("=")
        if name not in FAULTS or not n.isdigit() or int(n) < 1:
            raise SystemExit(f"bench/multihost.py: --reps-of {item!r}: say FAULT=N with FAULT one of {FAULTS}, N >= 1")
        out[name] = int(n)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=10, help="repetitions of each fault (default 10)")
    ap.add_argument("--reps-of", action="append", default=[], metavar="FAULT=N",
                    help="other repetitions for one fault (for the slow ones on a loaded machine)")
    ap.add_argument("--fault", action="append", choices=FAULTS,
                    help="measure only these faults (repeatable; default all, in the order " + ", ".join(FAULTS) + ")")
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds of face changes for the latency (default 30)")
    ap.add_argument("--hold", type=float, default=3.0,
                    help="seconds the robots must keep their face while the FER host is down (default 3)")
    args = ap.parse_args()
    reps = _reps_of(args)
    faults = [f for f in FAULTS if f in (args.fault or FAULTS)]
    why = can_make_namespaces()
    if why:
        print(f"bench/multihost.py: {why}", file=sys.stderr)
        return 2
    sweep_stale()
    from ferhal.demo import prepare_scenes

    started = time.monotonic()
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
                if one_host:
                    continue
                for fault in faults:
                    t = time.monotonic()
                    lines.extend(_fault(run, fault, reps[fault], args.hold))
                    print(f"# {fault}: {time.monotonic() - t:.0f} s", file=sys.stderr, flush=True)
                dead = run.dead()
                lines.append(f"processes that died by themselves: {dead or 'none'}")
            finally:
                run.stop()
                net.destroy()
        for line in lines:
            print(line)
        print(f"# whole run {time.monotonic() - started:.0f} s", file=sys.stderr)
    return 0


def _fault(run: LabRun, fault: str, reps: int, hold: float) -> list[str]:
    """Provoke ``fault`` ``reps`` times; its result lines."""
    if fault == "link":
        return [_p(_link_recovery(run, reps), "link down 5 s -> iCub current face after it returns")]
    if fault == "reboot":
        return [_p(_reboot_recovery(run, reps), "pc-icub rebooted -> iCub current face after start")]
    if fault == "broker":
        face, online, up, stale_face, wills = _broker_recovery(run, reps)
        return [_p(up, "broker host SIGKILLed -> its restarted broker answers a subscriber (after its start)"),
                _p(face, "broker host SIGKILLed, face changed meanwhile -> iCub current face after its start"),
                _p(online, "broker host SIGKILLed -> every node's retained status online after its start"),
                f"broker host down: the iCub kept the old face until the restart in {stale_face} of {reps}; a read"
                f" after the restart saw a node offline (its stored will) in {wills} of {reps}"]
    if fault == "fer":
        node, fer, back, moved = _fer_recovery(run, reps, hold)
        return [_p(node, "FER host SIGKILLed -> ferhal/status/s-1 offline (its will)"),
                _p(fer, "FER host SIGKILLed -> ferhal/status/s-1-fer1 offline (its will)"),
                f"FER host down, camera showing another face for {hold:g} s: a robot changed face in {moved}"
                f" of {reps} repetitions (the smoothing rules: none, the last decided face stays)",
                _p(back, "FER host started again -> iCub current face")]
    face, up = _camera_switch(run, reps)
    return [_p(up, "cam_source switched: pc-a restarted -> its broker accepts (the camera hosts start then)"),
            _p(face, "cam_source switched (pc-a, pc-webcam, pc-pepper restarted) -> iCub shows the new camera's"
               " face after pc-a's start")]


if __name__ == "__main__":
    sys.exit(main())
