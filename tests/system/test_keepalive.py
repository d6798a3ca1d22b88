"""A pulled cable is noticed in seconds: the bus client's TCP keep-alive and TCP_USER_TIMEOUT (DECISIONS).

Two namespace hosts: mosquitto on one, a bus client on the other with MQTT keep-alive 60 s, so
paho alone would notice a dead connection only after 60-90 s and TCP's retransmissions after
about 15 minutes. The cable is pulled while a QoS 1 message waits for its PUBACK.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from netns import Lab, can_make_namespaces

pytestmark = pytest.mark.skipif(bool(why := can_make_namespaces()), reason=f"multi-host tests: {why}")

MOSQUITTO = "/usr/sbin/mosquitto"
BROKER_IP = "10.77.1.1"
#: DECISIONS: tests allow 10 s for recovery; noticing is given 25 s (the socket gives up after 10 s of silence)
NOTICE_DEADLINE, RECOVERY_DEADLINE = 25.0, 10.0

CLIENT = r"""
import sys, time
from ferhal.bus import connect
bus = connect(sys.argv[1], node="ka-probe", keepalive=60, reconnect_min=0.2, reconnect_max=1.0)
print("connected", flush=True)
sys.stdin.readline()  # the cable is out now
bus.publish("test/keepalive", b"while-cut", qos=1)
t = time.monotonic()
while bus.connected and time.monotonic() - t < 120:
    time.sleep(0.02)
print(f"noticed {time.monotonic() - t:.2f}", flush=True)
sys.stdin.readline()  # the cable is back
t = time.monotonic()
while not bus.connected and time.monotonic() - t < 60:
    time.sleep(0.02)
print(f"reconnected {time.monotonic() - t:.2f}", flush=True)
bus.close()
"""


def _line(proc: subprocess.Popen[str], timeout: float) -> str:
    """The client's next line, or fail after ``timeout`` seconds (its stdout is a pipe read by a thread)."""
    import queue
    import threading

    q: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: q.put(proc.stdout.readline() if proc.stdout else ""), daemon=True).start()
    try:
        return q.get(timeout=timeout).strip()
    except queue.Empty:
        pytest.fail(f"the client said nothing for {timeout:g} s")


def test_cut_cable_noticed_in_seconds_and_recovered(tmp_path: Path) -> None:
    lab = Lab({"ka-broker": BROKER_IP, "ka-client": "10.77.1.2"}, name="keepalive")
    procs: list[subprocess.Popen[str]] = []
    try:
        lab.create()
        conf = tmp_path / "mosquitto.conf"
        conf.write_text(f"listener 1883 {BROKER_IP}\nallow_anonymous true\n")
        log = open(tmp_path / "mosquitto.log", "w")
        procs.append(subprocess.Popen(lab.cmd("ka-broker", [MOSQUITTO, "-c", str(conf)]), stdout=log,
                                      stderr=subprocess.STDOUT, text=True))
        log.close()
        deadline = time.monotonic() + 10
        while not lab.reachable("ka-client", BROKER_IP, 1883):
            assert time.monotonic() < deadline, "mosquitto did not start in the broker's namespace"
            time.sleep(0.2)
        client = subprocess.Popen(lab.cmd("ka-client", [sys.executable, "-c", CLIENT, f"mqtt://{BROKER_IP}:1883"]),
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        procs.append(client)
        assert _line(client, 15) == "connected"
        lab.link("ka-client", up=False)
        assert client.stdin is not None
        client.stdin.write("\n")
        client.stdin.flush()
        said = _line(client, NOTICE_DEADLINE + 5)
        assert said.startswith("noticed ")
        noticed = float(said.split()[1])
        assert noticed < NOTICE_DEADLINE, f"the dead connection took {noticed} s to notice"
        lab.link("ka-client", up=True)
        client.stdin.write("\n")
        client.stdin.flush()
        said = _line(client, RECOVERY_DEADLINE + 5)
        assert said.startswith("reconnected ")
        assert float(said.split()[1]) < RECOVERY_DEADLINE
        print(f"noticed after {noticed:.2f} s, {said}")
        assert client.wait(timeout=10) == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=5)
        lab.destroy()
