"""The lab example on five network-namespace hosts, with faults: each fault's outcome is checked.

One lab is started for the module (the FER model takes a while to load); the tests run in order
and each leaves the lab running and showing a known face. After every fault: no process died by
itself, and every status topic tells the truth.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator

import pytest
from multihost import EXAMPLE, HAPPY_MOUTH, HOSTS, NEUTRAL_MOUTH, NODES, OFFLINE, LabRun, poll
from netns import Lab, can_make_namespaces, sweep_stale

#: Pepper's FaceLeds colours (docs/HARDWARE.md §3, the default palette): happy green, neutral white
GREEN, WHITE = 0x00FF00, 0xFFFFFF
#: DECISIONS: recovery after a link outage is allowed 10 s in tests (the goal, 2 s, is measured in bench/)
RECOVERY_DEADLINE = 10.0

pytestmark = pytest.mark.skipif(bool(why := can_make_namespaces()), reason=f"multi-host tests: {why}")


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LabRun]:
    if not EXAMPLE.exists():
        pytest.fail(f"{EXAMPLE} is not beside the tests (run from a checkout)")
    from ferhal.demo import prepare_scenes

    sweep_stale()
    folder = tmp_path_factory.mktemp("multihost")
    prepare_scenes(folder / "scenes", fps=1, hold=1.0)  # 0000.png: the astronaut (happy), 0001.png: Grace (neutral)
    scenes = {"happy": folder / "scenes" / "0000.png", "neutral": folder / "scenes" / "0001.png"}
    net = Lab(HOSTS)
    run: LabRun | None = None
    try:
        net.create()
        run = LabRun(net, folder, scenes)
        run.start()
        poll(lambda: run.icub.state.mouth == HAPPY_MOUTH, 90, "the iCub to smile (the whole lab up)", step=0.2)
        poll(lambda: run.fades(GREEN) >= 1, 30, "Pepper's face LEDs green", step=0.2)
        yield run
    finally:
        if run is not None:
            run.stop()
            for key in (*NODES, "naoqi", "obs"):
                print(f"--- {key}\n{run.tail(key)}")
        net.destroy()


def _mouth(face: str) -> int:
    return HAPPY_MOUTH if face == "happy" else NEUTRAL_MOUTH


def _switch(lab: LabRun, face: str) -> None:
    """Show ``face`` to the camera and wait for the iCub to show it."""
    lab.show(face)
    poll(lambda: lab.icub.state.mouth == _mouth(face), 30, f"the iCub to show {face}", step=0.1)


def _online_truthfully(lab: LabRun, nodes: tuple[str, ...] = NODES) -> None:
    """Every node's last status is not offline (a node that runs says so, within one heartbeat)."""
    def ok() -> bool:
        st = lab.statuses()
        return all(n in st and st[n].get("state") != OFFLINE for n in nodes)
    poll(ok, 15, f"the statuses of {nodes} to say they run (last: {lab.statuses()})", step=0.2)


def test_lab_runs_across_hosts(lab: LabRun) -> None:
    assert lab.dead() == []
    assert lab.icub.errors.get("garbled", 0) == 0
    _online_truthfully(lab)
    # the addresses exist only inside the hosts: the machine's own namespace has none of them
    import subprocess

    assert "10.77.0." not in subprocess.run(["ip", "-4", "addr"], capture_output=True, text=True, check=True).stdout


def test_link_down_5s_then_up(lab: LabRun) -> None:
    _switch(lab, "happy")
    others = ("pc-a", "s-1", "pc-pepper", "pc-webcam")
    lost_before = {n: lab.tail(n, 10**7).count("lost the connection") for n in others}
    t0 = time.monotonic()
    lab.lab.link("pc-icub", up=False)
    try:
        lab.show("neutral")  # the face changes while pc-icub is cut off
        poll(lambda: lab.fades(WHITE) >= 1 and (lab.obs.latest("ferhal/expressions/pepper") or {}).get(
            "category") == "neutral", 15, "Pepper (still connected) to turn neutral", step=0.1)
        assert lab.icub.state.mouth == HAPPY_MOUTH  # the cut-off robot could not have heard of it
        time.sleep(max(0.0, 5.0 - (time.monotonic() - t0)))
    finally:
        lab.lab.link("pc-icub", up=True)
    took = poll(lambda: lab.icub.state.mouth == NEUTRAL_MOUTH, RECOVERY_DEADLINE,
                "the iCub to show the current face after the link returned", step=0.05)
    print(f"iCub showed the current face {took:.2f} s after the link returned")
    assert lab.dead() == []
    # the others never noticed: no other node went offline during the outage
    went_offline = [m for m in lab.obs.since(t0) if m.get("topic", "").startswith("ferhal/status/")
                    and m.get("state") == OFFLINE and not m["topic"].startswith("ferhal/status/pc-icub")]
    assert went_offline == []
    assert {n: lab.tail(n, 10**7).count("lost the connection") for n in others} == lost_before
    _online_truthfully(lab)


def test_fer_host_killed(lab: LabRun) -> None:
    _switch(lab, "happy")
    lab.kill_host("s-1")
    # its status goes offline through its will (the broker publishes it when the connection dies)
    poll(lambda: (lab.statuses().get("s-1") or {}).get("state") == OFFLINE, 15, "s-1's status offline (its will)")
    poll(lambda: (lab.statuses().get("s-1-fer1") or {}).get("state") == OFFLINE, 15, "s-1-fer1's status offline")
    # no model output: the manager's filter gets no input, so the robots keep the last decided face
    lab.show("neutral")
    time.sleep(3)
    assert lab.icub.state.mouth == HAPPY_MOUTH
    assert (lab.obs.latest("ferhal/expressions/pepper") or {}).get("category") == "happy"
    assert lab.dead() == ["s-1 (exit -9)"]
    lab.start_node("s-1")
    poll(lambda: lab.icub.state.mouth == NEUTRAL_MOUTH, 60, "the iCub neutral once s-1 is back", step=0.2)
    assert lab.dead() == []
    _online_truthfully(lab)


def test_robot_host_rebooted(lab: LabRun) -> None:
    _switch(lab, "neutral")
    lab.kill_host("pc-icub")
    poll(lambda: not lab.icub.host_open, 15, "the iCub driver to let go of the pty")
    lab.show("happy")
    poll(lambda: (lab.obs.latest("ferhal/expressions/pepper") or {}).get("category") == "happy", 30,
         "the others to move on to happy")
    before = len(lab.icub.commands)
    lab.start_node("pc-icub")
    poll(lambda: len(lab.icub.commands) > before and lab.icub.state.mouth == HAPPY_MOUTH, 60,
         "the rebooted pc-icub to rejoin and show the current face", step=0.1)
    assert lab.dead() == []
    _online_truthfully(lab)


def test_broker_sigkilled_and_restarted(lab: LabRun) -> None:
    """What works without persistence: pc-a's supervisor restarts the broker, every node reconnects by itself."""
    _switch(lab, "happy")
    t0 = time.monotonic()
    old = lab.broker_pid()
    os.kill(old, signal.SIGKILL)
    poll(lambda: lab.broker_pid(default=old) != old, 30, "pc-a's supervisor to restart the broker", step=0.2)
    poll(lambda: lab.lab.reachable("obs", HOSTS["pc-a"], 1883), 30, "the restarted broker", step=0.3)
    # every node comes back and says so again (statuses are re-published on each reconnect)
    def back(node: str) -> bool:
        return any(m.get("topic") == f"ferhal/status/{node}" and m.get("state") != OFFLINE for m in lab.obs.since(t0))
    poll(lambda: all(back(n) for n in NODES), 30, "every node's status again after the broker restart", step=0.2)
    _switch(lab, "neutral")  # the whole pipeline runs again: camera -> pc-a -> s-1 -> managers -> robots
    poll(lambda: (lab.obs.latest("ferhal/expressions/pepper") or {}).get("category") == "neutral", 30, "Pepper too")
    assert lab.dead() == []
    _online_truthfully(lab)


def test_broker_sigkilled_keeps_retained_with_persistence(lab: LabRun) -> None:
    """With ``[persistence] mode = "sync"``: nothing retained is lost; a robot that restarts after it shows the face."""
    _switch(lab, "happy")
    old = lab.broker_pid()
    os.kill(old, signal.SIGKILL)
    poll(lambda: lab.broker_pid(default=old) != old, 30, "pc-a's supervisor to restart the broker", step=0.2)
    poll(lambda: lab.lab.reachable("obs", HOSTS["pc-a"], 1883), 30, "the restarted broker", step=0.3)
    kept = lab.retained("ferhal/expressions/icub")
    assert kept is not None and kept.get("category") == "happy", kept
    lab.kill_host("pc-icub")
    poll(lambda: not lab.icub.host_open, 15, "the iCub driver to let go of the pty")
    before = len(lab.icub.commands)
    lab.start_node("pc-icub")
    poll(lambda: len(lab.icub.commands) > before and lab.icub.state.mouth == HAPPY_MOUTH, 60,
         "pc-icub to show the retained face after the broker restart", step=0.1)
    assert lab.dead() == []
    _online_truthfully(lab)


def test_camera_switched_with_set(lab: LabRun) -> None:
    _switch(lab, "happy")
    # Pepper's camera looks at a neutral face. The two camera hosts and the router (pc-a, with the broker) are
    # started again with --set cam_source=pepper; the other hosts keep running and reconnect by themselves.
    # pc-webcam stops while the broker is up (a tool closing while its bus reconnects used to leave "online"
    # retained; tests/bus/test_status.py::test_a_reconnect_racing_close_says_goodbye_not_online).
    lab.cam_source = "pepper"
    fades = lab.fades(WHITE)
    for node in ("pc-webcam", "pc-pepper", "pc-a"):
        lab.procs[node].terminate()
        lab.procs[node].wait(timeout=20)
    lab.start_node("pc-a")
    poll(lambda: lab.lab.reachable("obs", HOSTS["pc-a"], 1883), 30, "the broker on pc-a", step=0.3)
    lab.start_node("pc-webcam")
    lab.start_node("pc-pepper")
    poll(lambda: lab.icub.state.mouth == NEUTRAL_MOUTH, 60, "the iCub to show what Pepper's camera sees", step=0.2)
    poll(lambda: lab.fades(WHITE) > fades, 30, "Pepper white")
    # the statuses say what runs now: pc-webcam's camera is off (its `when` is false), pc-pepper runs its camera
    def says(node: str, detail: str) -> bool:
        st = lab.statuses().get(node) or {}
        return st.get("state") == "online" and str(st.get("detail", "")).startswith(detail)
    poll(lambda: says("pc-webcam", "0 process(es)"), 15, f"pc-webcam to run nothing: {lab.statuses().get('pc-webcam')}")
    poll(lambda: says("pc-pepper", "2 process(es)"), 15, f"pc-pepper to run 2: {lab.statuses().get('pc-pepper')}")
    poll(lambda: (lab.statuses().get("pc-pepper-camera1") or {}).get("state") == "online", 15, "Pepper's camera on")
    webcam = lab.retained("ferhal/status/pc-webcam-camera1")  # the stopped camera does not claim to run
    assert webcam is None or webcam.get("state") == OFFLINE, webcam
    assert lab.dead() == []
    _online_truthfully(lab)
