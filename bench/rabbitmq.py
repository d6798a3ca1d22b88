"""The lab example on a two-node RabbitMQ cluster against ferhal-broker: start time, latency, robot restart.

Uses the multi-host test harness (tests/system/netns.py, multihost.py, rabbitmq.py; root needed).
In the same run, one after the other: the five lab hosts with ferhal-broker on pc-a (the peer), then
the same hosts with two RabbitMQ nodes (mq-a, mq-b) and the nodes spread over them as in
tests/system/test_rabbitmq.py (pc-icub and pc-webcam on mq-b, the rest on mq-a). Reported: the
seconds each RabbitMQ node took from start to a CONNACK, capture -> iCub face latency, and pc-icub
rebooted -> the iCub showing the face chosen meanwhile (on RabbitMQ this waits for the manager's
repeated decision: the retained one is on the other node).
Run: ``sudo .venv/bin/python bench/rabbitmq.py [--reps 5] [--seconds 20]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "system"))

from multihost import HOSTS as LAB_HOSTS  # noqa: E402
from multihost import LabRun  # noqa: E402
from netns import Lab, can_make_namespaces, sweep_stale  # noqa: E402
from rabbitmq import Cluster, missing  # noqa: E402

_spec = importlib.util.spec_from_file_location("bench_multihost", Path(__file__).with_name("multihost.py"))
assert _spec is not None and _spec.loader is not None
bench_multihost = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_multihost)

HOSTS = {**LAB_HOSTS, "mq-a": "10.77.0.11", "mq-b": "10.77.0.12"}
A, B = "mqtt://10.77.0.11:1883", "mqtt://10.77.0.12:1883"
#: which cluster node each host's ferhal uses (as tests/system/test_rabbitmq.py)
ON = {"pc-a": A, "s-1": A, "pc-pepper": A, "pc-webcam": B, "pc-icub": B, "obs": A}


def _run(folder: Path, scenes: dict[str, Path], rabbit: bool, args: argparse.Namespace) -> list[str]:
    """One lab (ferhal-broker or the RabbitMQ cluster): its figures as lines."""
    net = Lab(HOSTS if rabbit else LAB_HOSTS, name="rmq" if rabbit else "five")
    cluster = Cluster(net, ["mq-a", "mq-b"], folder / "rabbitmq") if rabbit else None
    run: LabRun | None = None
    lines = []
    label = "RabbitMQ 2-node cluster" if rabbit else "ferhal-broker on pc-a"
    try:
        net.create()
        folder.mkdir()
        if cluster is not None:
            cluster.start(seen_from="obs")
            lines.append("RabbitMQ node start -> CONNACK: "
                         + ", ".join(f"{n.host} {n.started_in:.1f} s" for n in cluster.nodes))
        changes = bench_multihost.Changes()
        run = LabRun(net, folder, scenes, on_change=changes, brokers=ON if rabbit else None, own_broker=not rabbit)
        run.start()
        bench_multihost._flip(run, "happy", 120)
        lat = bench_multihost._measure_latency(run, changes, args.seconds)
        lines.append(bench_multihost._p(lat, f"capture -> iCub face, {label}", "ms"))
        reboot = bench_multihost._reboot_recovery(run, args.reps)
        lines.append(bench_multihost._p(reboot, f"pc-icub rebooted -> iCub current face after start, {label}"))
    finally:
        if run is not None:
            run.stop()
        if cluster is not None:
            cluster.stop()
        net.destroy()
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5, help="pc-icub reboots per broker (default 5)")
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds of face changes for the latency (default 20)")
    args = ap.parse_args()
    why = can_make_namespaces() or missing()
    if why:
        print(f"bench/rabbitmq.py: {why}", file=sys.stderr)
        return 2
    sweep_stale()
    from ferhal.demo import prepare_scenes

    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        prepare_scenes(base / "scenes", fps=1, hold=1.0)
        scenes = {"happy": base / "scenes" / "0000.png", "neutral": base / "scenes" / "0001.png"}
        lines = _run(base / "ferhal", scenes, False, args) + _run(base / "rabbit", scenes, True, args)
        for line in lines:
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
