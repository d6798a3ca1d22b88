"""Two-site bridge: ferhal-broker's ``[[bridge]]`` against mosquitto's bridge, latency added and throughput, one run.

Two network namespaces (root needed): site B runs mosquitto; site A runs the bridge under test,
ferhal-broker with a ``[[bridge]]`` or mosquitto with a ``connection`` section, each copying
``bench/#`` out at QoS 1. A third row publishes straight to B (no bridge), the floor. Latency:
a Python client at A publishes QoS 1 messages stamped with the wall clock every 10 ms, a Python
client at B subscribes (the namespaces share the clock). Throughput: ``mosquitto_pub -l -q 1`` at A
(a load generator that is not the bottleneck) sends N lines (every broker's per-client queue raised
to 100000, so a burst is not cut at the default 1000), ``mosquitto_sub -C N -q 1`` at B counts
them; messages/s from the first publish to the last arrival.
Run: ``sudo .venv/bin/python bench/bridge.py [--n 5000] [--latency 300]``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "system"))

from netns import Lab, can_make_namespaces, sweep_stale  # noqa: E402

A, B = "10.77.3.1", "10.77.3.2"
MOSQUITTO = "/usr/sbin/mosquitto"

SUB = r"""
import sys, time, paho.mqtt.client as mqtt
n = int(sys.argv[2]); got = []
def on_message(c, u, m):
    got.append((time.time_ns() - int(m.payload)) / 1e6)
    if len(got) >= n: c.disconnect()
c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
c.on_message = on_message
c.on_connect = lambda c, u, f, r, p: (c.subscribe("bench/#", 1), print("ready", flush=True))
c.connect(sys.argv[1], 1883)
deadline = time.monotonic() + 120
while len(got) < n and time.monotonic() < deadline:
    c.loop(0.05)
print(" ".join(f"{x:.3f}" for x in got), flush=True)
"""
PUB = r"""
import sys, time, paho.mqtt.client as mqtt
c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
c.connect(sys.argv[1], 1883); c.loop_start()
for i in range(int(sys.argv[2])):
    c.publish("bench/lat", str(time.time_ns()), qos=1).wait_for_publish(5)
    time.sleep(0.01)
c.loop_stop()
"""


def _wait(lab: Lab, host: str, addr: str) -> None:
    deadline = time.monotonic() + 15
    while not lab.reachable(host, addr, 1883):
        if time.monotonic() > deadline:
            raise SystemExit(f"no broker on {addr}")
        time.sleep(0.2)


def _site_a(kind: str, folder: Path) -> list[str]:
    if kind == "ferhal":
        conf = folder / "a.toml"
        conf.write_text(f'[limits]\nmax_queued_messages = 100000\n[[bridge]]\nname = "b"\nremote = "mqtt://{B}:1883"\n'
                        '[[bridge.topics]]\npattern = "bench/#"\ndirection = "out"\nqos = 1\n')
        return [sys.executable, "-m", "ferhal.broker.cli", f"--host={A}", "--port=1883", f"--config={conf}", "-q"]
    conf = folder / "a.conf"
    conf.write_text(f"listener 1883 {A}\nallow_anonymous true\nmax_queued_messages 100000\n"
                    f"connection b\naddress {B}:1883\ntopic bench/# out 1\ncleansession true\n")
    return [MOSQUITTO, "-c", str(conf)]


def _run(lab: Lab, target: str, n: int, nlat: int) -> tuple[list[float], float]:
    sub = subprocess.Popen(lab.cmd("site-b", [sys.executable, "-c", SUB, B, str(nlat)]), stdout=subprocess.PIPE,
                           text=True)
    assert sub.stdout is not None
    sub.stdout.readline()  # ready
    time.sleep(1.0)  # the bridge's own subscription is in place well before this
    subprocess.run(lab.cmd("site-a", [sys.executable, "-c", PUB, target, str(nlat)]), check=True, timeout=120)
    lat = [float(x) for x in sub.stdout.readline().split()]
    sub.wait(timeout=30)
    counter = subprocess.Popen(lab.cmd("site-b", ["mosquitto_sub", "-h", B, "-t", "bench/tp", "-q", "1", "-C", str(n),
                                                  "-W", "60"]), stdout=subprocess.PIPE, text=True)
    time.sleep(1.0)
    lines = "".join(f"m{i}\n" for i in range(n))
    t0 = time.monotonic()
    subprocess.run(lab.cmd("site-a", ["mosquitto_pub", "-h", target, "-t", "bench/tp", "-q", "1", "-l"]),
                   input=lines, text=True, check=True, timeout=300)
    out, _ = counter.communicate(timeout=90)
    got = len(out.splitlines())
    if got < n:
        print(f"{target}: only {got} of {n} messages arrived within 60 s", file=sys.stderr)
    return lat, got / (time.monotonic() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000, help="messages for the throughput (default 5000)")
    ap.add_argument("--latency", type=int, default=300, help="messages for the latency (default 300)")
    args = ap.parse_args()
    why = can_make_namespaces()
    if why:
        print(f"bench/bridge.py: {why}", file=sys.stderr)
        return 2
    sweep_stale()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("direct", "ferhal", "mosquitto"):
            lab = Lab({"site-a": A, "site-b": B}, name=f"br{kind[0]}")
            procs = []
            try:
                lab.create()
                conf_b = Path(tmp) / "b.conf"
                conf_b.write_text(f"listener 1883 {B}\nallow_anonymous true\nmax_queued_messages 100000\n")
                procs.append(subprocess.Popen(lab.cmd("site-b", [MOSQUITTO, "-c", str(conf_b)]),
                                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
                _wait(lab, "site-b", B)
                target = B
                if kind != "direct":
                    procs.append(subprocess.Popen(lab.cmd("site-a", _site_a(kind, Path(tmp))),
                                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
                    _wait(lab, "site-a", A)
                    target = A
                lat, rate = _run(lab, target, args.n, args.latency)
                lat.sort()
                rows.append((kind, len(lat), statistics.median(lat), lat[int(0.99 * (len(lat) - 1))], rate))
            finally:
                for p in procs:
                    p.kill()
                    p.wait(timeout=5)
                lab.destroy()
    print("| path | n | latency p50 | p99 | throughput (QoS 1) |")
    print("|---|---|---|---|---|")
    names = {"direct": "A's client straight to B's mosquitto (no bridge)",
             "ferhal": "ferhal-broker [[bridge]] at A -> mosquitto at B",
             "mosquitto": "mosquitto bridge at A -> mosquitto at B"}
    for kind, n, p50, p99, rate in rows:
        print(f"| {names[kind]} | {n} | {p50:.2f} ms | {p99:.2f} ms | {rate:,.0f} msg/s |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
