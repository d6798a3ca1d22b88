"""The lab example on a two-node RabbitMQ cluster (its MQTT plugin), the nodes spread over both (issue 13).

No ferhal-broker runs: each host points ferhal at one RabbitMQ node by URL (mq-a on 10.77.0.11,
mq-b on 10.77.0.12). pc-a (forward, the manager's computing instance), s-1 (FER) and pc-pepper
use mq-a; pc-webcam and pc-icub use mq-b, so frames, decisions and statuses all cross the
cluster. The cluster and the lab start once for the module; the tests run in order.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from multihost import EXAMPLE, HAPPY_MOUTH, NEUTRAL_MOUTH, NODES, OFFLINE, LabRun, Observer, poll
from netns import Lab, can_make_namespaces, sweep_stale
from rabbitmq import Cluster, missing

#: Pepper's FaceLeds colours (docs/HARDWARE.md §3, the default palette): happy green, neutral white
GREEN, WHITE = 0x00FF00, 0xFFFFFF
HOSTS = {"pc-a": "10.77.0.1", "s-1": "10.77.0.2", "pc-icub": "10.77.0.3", "pc-pepper": "10.77.0.4",
         "pc-webcam": "10.77.0.5", "obs": "10.77.0.9", "mq-a": "10.77.0.11", "mq-b": "10.77.0.12"}
A, B = "mqtt://10.77.0.11:1883", "mqtt://10.77.0.12:1883"
#: which cluster node each host's ferhal uses
ON = {"pc-a": A, "s-1": A, "pc-pepper": A, "pc-webcam": B, "pc-icub": B, "obs": A}
#: the tool nodes `ferhal run` starts in the lab example (their statuses are ferhal/status/<node>-<kind><n>)
TOOLS = ("s-1-fer1", "pc-icub-driver1", "pc-pepper-driver1", "pc-webcam-camera1")

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(bool(why := can_make_namespaces()), reason=f"multi-host tests: {why}")]


class Rabbit:
    """The cluster, the lab on it, and an observer on each cluster node."""

    def __init__(self, cluster: Cluster, run: LabRun, obs_b: Observer) -> None:
        self.cluster = cluster
        self.run = run
        self.obs = {A: run.obs, B: obs_b}


@pytest.fixture(scope="module")
def rabbit(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rabbit]:
    if why := missing():
        pytest.fail(why)
    if not EXAMPLE.exists():
        pytest.fail(f"{EXAMPLE} is not beside the tests (run from a checkout)")
    from ferhal.demo import prepare_scenes

    sweep_stale()
    folder = tmp_path_factory.mktemp("rabbitmq")
    prepare_scenes(folder / "scenes", fps=1, hold=1.0)  # 0000.png: the astronaut (happy), 0001.png: Grace (neutral)
    scenes = {"happy": folder / "scenes" / "0000.png", "neutral": folder / "scenes" / "0001.png"}
    net = Lab(HOSTS)
    cluster = Cluster(net, ["mq-a", "mq-b"], folder / "rabbitmq")
    run: LabRun | None = None
    try:
        net.create()
        cluster.start(seen_from="obs")
        print("RabbitMQ nodes accepted MQTT after", [round(n.started_in or 0, 1) for n in cluster.nodes], "s")
        run = LabRun(net, folder, scenes, brokers=ON, own_broker=False)
        obs_b = run.watch("obs-b", B)
        run.start()
        poll(lambda: run.icub.state.mouth == HAPPY_MOUTH, 120, "the iCub to smile (the whole lab up)", step=0.2)
        poll(lambda: run.fades(GREEN) >= 1, 30, "Pepper's face LEDs green", step=0.2)
        yield Rabbit(cluster, run, obs_b)
    finally:
        if run is not None:
            run.stop()
            for key in (*NODES, "naoqi", "obs", "obs-b"):
                print(f"--- {key}\n{run.tail(key)}")
        cluster.stop()
        net.destroy()


def _status(rabbit: Rabbit, url: str) -> dict[str, str]:
    """``ferhal status --json`` run on host obs against cluster node ``url``: node -> state."""
    r = subprocess.run(rabbit.run.lab.cmd("obs", [sys.executable, "-m", "ferhal.cli", "status", "--json",
                                                  f"--broker={url}"]), capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return {row["node"]: row["state"] for row in json.loads(r.stdout)}


def _online(rabbit: Rabbit, url: str) -> None:
    """Every node and tool of the lab is online in the statuses the observer on ``url`` saw."""
    obs = rabbit.obs[url]

    def ok() -> bool:
        st = rabbit.run.statuses(obs)
        return all((st.get(n) or {}).get("state") == "online" for n in (*NODES, *TOOLS))
    poll(ok, 20, f"every status online on {url} (last: {rabbit.run.statuses(obs)})", step=0.2)


def _switch(rabbit: Rabbit, face: str) -> None:
    run = rabbit.run
    run.show(face)
    mouth = HAPPY_MOUTH if face == "happy" else NEUTRAL_MOUTH
    poll(lambda: run.icub.state.mouth == mouth, 30, f"the iCub to show {face}", step=0.1)
    poll(lambda: (run.obs.latest("ferhal/expressions/pepper") or {}).get("category") == face, 30, f"Pepper {face}")


def test_semantics_that_differ_from_ferhal_broker(rabbit: Rabbit) -> None:
    """What README "A clustered broker: RabbitMQ" says differs, measured on this cluster (RabbitMQ 3.10)."""
    probe = Path(__file__).with_name("rabbitmq.py")
    r = subprocess.run(rabbit.run.lab.cmd("obs", [sys.executable, str(probe), "10.77.0.11", "10.77.0.12"]),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    print("RabbitMQ semantics:", got)
    assert got == {
        "retained_exact_same_node": True,  # the positive control of the next two
        "retained_wildcard_same_node": False,  # retained messages reach exact-topic subscriptions only ...
        "retained_exact_other_node": False,  # ... on the node that received them
        "live_across_nodes": True,
        "qos2_delivered_as": 1,
        "topic_with_dot_arrives_as": "fhprobe/live/a/b",
        "topic_with_star_arrives_as": "fhprobe/live/a+b",
        "sys_topics": False,
    }


def test_expressions_reach_both_robots_across_the_cluster(rabbit: Rabbit) -> None:
    run = rabbit.run
    assert run.dead() == []
    greens, whites = run.fades(GREEN), run.fades(WHITE)
    _switch(rabbit, "neutral")  # the camera (mq-b) -> pc-a (mq-a) -> s-1 (mq-a) -> pc-a -> pc-icub (mq-b)
    poll(lambda: run.fades(WHITE) > whites, 30, "Pepper's face LEDs white")
    _switch(rabbit, "happy")
    poll(lambda: run.fades(GREEN) > greens, 30, "Pepper's face LEDs green again")
    assert run.icub.errors.get("garbled", 0) == 0
    # both observers saw the decisions: pc-icub's manager publishes through mq-b, pc-pepper's through mq-a
    for url in (A, B):
        for robot in ("icub", "pepper"):
            seen = rabbit.obs[url].latest(f"ferhal/expressions/{robot}") or {}
            assert seen.get("category") == "happy", (url, robot, seen)


def test_status_lists_every_node_online_on_either_cluster_node(rabbit: Rabbit) -> None:
    for url in (A, B):
        _online(rabbit, url)
        states = _status(rabbit, url)  # one heartbeat period: RabbitMQ gives a wildcard no retained status
        assert {n: states.get(n) for n in (*NODES, *TOOLS)} == {n: "online" for n in (*NODES, *TOOLS)}, url


def test_sigkilled_node_is_offline_on_both_sides(rabbit: Rabbit) -> None:
    run = rabbit.run
    _switch(rabbit, "happy")
    run.kill_host("s-1")  # s-1 uses mq-a: its wills are published there, and reach subscribers of mq-b too
    for url in (A, B):
        for node in ("s-1", "s-1-fer1"):
            poll(lambda u=url, n=node: (run.statuses(rabbit.obs[u]).get(n) or {}).get("state") == OFFLINE, 20,
                 f"{node} offline (its will) as seen on {url}")
    assert run.dead() == ["s-1 (exit -9)"]
    # a `ferhal status` started now: the dead node's retained will does not reach a wildcard subscription
    states = _status(rabbit, A)
    assert "s-1" not in states and "s-1-fer1" not in states, states
    assert states.get("pc-a") == "online" and states.get("pc-icub-driver1") == "online", states
    run.start_node("s-1")
    _switch(rabbit, "neutral")
    assert run.dead() == []
    for url in (A, B):
        _online(rabbit, url)


def test_robot_host_restarted_shows_the_current_face(rabbit: Rabbit) -> None:
    """pc-icub (on mq-b) restarts after the face changed; the retained decision is on mq-a, out of its reach."""
    run = rabbit.run
    _switch(rabbit, "neutral")
    run.kill_host("pc-icub")
    poll(lambda: not run.icub.host_open, 15, "the iCub driver to let go of the pty")
    run.show("happy")
    poll(lambda: (run.obs.latest("ferhal/expressions/pepper") or {}).get("category") == "happy", 30,
         "the others to move on to happy")
    before = len(run.icub.commands)
    t0 = time.monotonic()
    run.start_node("pc-icub")
    poll(lambda: len(run.icub.commands) > before and run.icub.state.mouth == HAPPY_MOUTH, 60,
         "the restarted pc-icub to show the current face (the manager's repeated decision)", step=0.1)
    print(f"pc-icub showed the current face {time.monotonic() - t0:.1f} s after its restart")
    assert run.dead() == []
    _online(rabbit, B)
