"""Two sites, each its own broker, joined by a ``[[bridge]]`` of ferhal-broker's config; the link between them cut.

Site A runs ferhal-broker with a bridge to site B's broker (ferhal-broker, or Debian's mosquitto).
QoS 1 messages published at A while the inter-site link is down all reach B's subscriber once it is
back (the bridge's queue); QoS 0 ones of that time may be lost (documented, counted only). QoS 1
messages published at B meanwhile (an ``in`` topic) reach A too: B keeps them for the bridge's persistent
session there. The ``in`` direction brings B's topics to A, and a ``both`` topic arrives once on each side
(no loop).
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from netns import Lab, can_make_namespaces

pytestmark = pytest.mark.skipif(bool(why := can_make_namespaces()), reason=f"multi-host tests: {why}")

A, B = "10.77.2.1", "10.77.2.2"
MOSQUITTO = "/usr/sbin/mosquitto"
N_QOS1, N_QOS0 = 20, 5
#: the link stays cut past the bus client's 10 s TCP_USER_TIMEOUT, so the bridge reconnects
CUT_S = 12.0

SUB = r"""
import sys
from ferhal.bus import connect
bus = connect(sys.argv[1], keepalive=60)
for pattern in sys.argv[2:]:
    bus.subscribe(pattern, lambda t, p: print(t, p.decode(), flush=True), qos=1, raw=True)
print("ready", flush=True)
sys.stdin.readline()
bus.close()
"""
PUB = r"""
import sys
from ferhal.bus import connect
bus = connect(sys.argv[1])
for line in sys.stdin:
    topic, payload, qos = line.split()
    bus.publish(topic, payload.encode(), qos=int(qos))
    bus.flush(5.0)
    print("sent", topic, flush=True)
bus.close()
"""


class Lines:
    """A subprocess's stdout lines, collected by a thread (never a blocking read in the test)."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        import threading

        self.proc, self.lines = proc, []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def wait_for(self, cond, timeout: float, what: str) -> None:  # noqa: ANN001
        deadline = time.monotonic() + timeout
        while not cond(self.lines):
            if time.monotonic() > deadline:
                pytest.fail(f"timed out after {timeout:g} s waiting for {what}; got {self.lines[-5:]}")
            time.sleep(0.05)


def _broker(lab: Lab, kind: str, host: str, addr: str, folder: Path, bridge_to: str | None) -> list[str]:
    if kind == "mosquitto":
        conf = folder / f"{host}-mosquitto.conf"
        conf.write_text(f"listener 1883 {addr}\nallow_anonymous true\n")
        return lab.cmd(host, [MOSQUITTO, "-c", str(conf)])
    conf = folder / f"{host}-broker.toml"
    text = ""
    if bridge_to:
        text = (f'[[bridge]]\nname = "to-b"\nremote = "mqtt://{bridge_to}:1883"\nreconnect_max = 2.0\n'
                '[[bridge.topics]]\npattern = "lab/#"\ndirection = "out"\nqos = 1\n'
                '[[bridge.topics]]\npattern = "remote/#"\ndirection = "in"\nqos = 1\n'
                '[[bridge.topics]]\npattern = "shared/#"\ndirection = "both"\nqos = 1\n')
    conf.write_text(text)
    return lab.cmd(host, [sys.executable, "-m", "ferhal.broker.cli", f"--host={addr}", "--port=1883",
                          f"--config={conf}"])


@pytest.mark.parametrize("site_b", ["ferhal-broker", "mosquitto"])
def test_bridge_across_a_cut_link(site_b: str, tmp_path: Path) -> None:
    lab = Lab({"site-a": A, "site-b": B}, name="sites")
    procs: list[subprocess.Popen[str]] = []

    def spawn(argv: list[str], name: str, pipe: bool = False) -> subprocess.Popen[str]:
        log = open(tmp_path / f"{name}.log", "w")
        p = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE if pipe else log,
                             stderr=log, text=True)
        log.close()
        procs.append(p)
        return p

    try:
        lab.create()
        spawn(_broker(lab, site_b, "site-b", B, tmp_path, None), "broker-b")
        spawn(_broker(lab, "ferhal-broker", "site-a", A, tmp_path, B), "broker-a")
        for host, addr in (("site-a", A), ("site-b", B)):
            deadline = time.monotonic() + 15
            while not lab.reachable(host, addr, 1883):
                assert time.monotonic() < deadline, f"the broker of {host} did not start"
                time.sleep(0.2)
        sub_b = Lines(spawn(lab.cmd("site-b", [sys.executable, "-c", SUB, f"mqtt://{B}:1883", "lab/#", "shared/#"]),
                            "sub-b", pipe=True))
        sub_a = Lines(spawn(lab.cmd("site-a", [sys.executable, "-c", SUB, f"mqtt://{A}:1883", "remote/#",
                                              "shared/#"]), "sub-a", pipe=True))
        pub_a = spawn(lab.cmd("site-a", [sys.executable, "-c", PUB, f"mqtt://{A}:1883"]), "pub-a", pipe=True)
        pub_b = spawn(lab.cmd("site-b", [sys.executable, "-c", PUB, f"mqtt://{B}:1883"]), "pub-b", pipe=True)
        sub_a.wait_for(lambda ls: "ready" in ls, 15, "site A's subscriber")
        sub_b.wait_for(lambda ls: "ready" in ls, 15, "site B's subscriber")

        def send(pub: subprocess.Popen[str], *lines: str) -> None:
            assert pub.stdin is not None
            pub.stdin.write("".join(f"{line}\n" for line in lines))
            pub.stdin.flush()

        # the bridge is up once a message gets across (it may still be connecting to B)
        for i in range(40):
            send(pub_a, f"lab/warmup w{i} 1")
            time.sleep(0.25)
            if any(line.startswith("lab/warmup") for line in sub_b.lines):
                break
        sub_b.wait_for(lambda ls: any(x.startswith("lab/warmup") for x in ls), 5, "the bridge to carry a message")

        lab.link("site-b", up=False)  # the inter-site link is cut
        send(pub_a, *[f"lab/q1/{i} m{i} 1" for i in range(N_QOS1)], *[f"lab/q0/{i} z{i} 0" for i in range(N_QOS0)])
        # and at site B, for the `in` direction: B keeps them for the bridge's persistent session there
        send(pub_b, *[f"remote/q1/{i} r{i} 1" for i in range(N_QOS1)])
        time.sleep(CUT_S)
        assert not any(x.startswith("lab/q1/") for x in sub_b.lines), "a message crossed a cut link"
        assert not any(x.startswith("remote/q1/") for x in sub_a.lines), "a message crossed a cut link"
        lab.link("site-b", up=True)
        want = {f"lab/q1/{i} m{i}" for i in range(N_QOS1)}
        sub_b.wait_for(lambda ls: want <= set(ls), 30, f"all {N_QOS1} QoS 1 messages at site B after the heal")
        want_in = {f"remote/q1/{i} r{i}" for i in range(N_QOS1)}
        sub_a.wait_for(lambda ls: want_in <= set(ls), 30,
                       f"all {N_QOS1} QoS 1 messages published at site B during the outage, at site A")
        qos0 = sum(1 for x in sub_b.lines if x.startswith("lab/q0/"))
        print(f"site B {site_b}: {N_QOS1}/{N_QOS1} QoS 1 and {qos0}/{N_QOS0} QoS 0 messages of the outage arrived")

        # the other direction, and a topic bridged both ways arrives once on each side (no loop)
        send(pub_b, "remote/x from-b 1")
        sub_a.wait_for(lambda ls: "remote/x from-b" in ls, 15, "site B's topic at site A (direction in)")
        send(pub_a, "shared/y once 1")
        sub_b.wait_for(lambda ls: "shared/y once" in ls, 15, "the both-ways topic at site B")
        sub_a.wait_for(lambda ls: "shared/y once" in ls, 15, "the both-ways topic at site A")
        time.sleep(2.0)  # a loop would have copied it back and forth many times by now
        assert sub_a.lines.count("shared/y once") == 1 and sub_b.lines.count("shared/y once") == 1
        assert all(p.poll() is None for p in procs), [p.args for p in procs if p.poll() is not None]
        broker_a = procs[1]  # ferhal-broker with the bridge: a clean stop closes both of the bridge's connections
        broker_a.terminate()
        assert broker_a.wait(timeout=15) == 0, (tmp_path / "broker-a.log").read_text()[-1500:]
        assert "Traceback" not in (tmp_path / "broker-a.log").read_text()
    finally:
        for p in procs:  # SIGTERM first: the processes say goodbye (and save their coverage data)
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        for f in sorted(tmp_path.glob("broker-*.log")):
            print(f.name, f.read_text()[-1500:])
        lab.destroy()
