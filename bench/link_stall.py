"""Benchmark: device -> bus traffic of ferhal-link while its device stops reading.

The device (the master side of a pty) never reads and sends a status every 50 ms; a publisher
sends 3.6 KB messages towards it at 100/s, so the pty fills and every write blocks for its 2 s
timeout. Measured: how many of the device's statuses reach the bus during the run (plus 1 s), and the
silences between arrivals (from the start to the end of the run). ``writer`` is
ferhal-link's design (a writer thread behind a bounded drop-oldest queue); its peer ``inline`` is
the earlier design, writing to the device from the MQTT network thread, run in the same process
against the same ferhal-broker.

    python bench/link_stall.py [--seconds 8]
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import subprocess
import sys
import threading
import time
import tty

import ferhal
from ferhal.link import LinkBridge, LinkRunner, SerialDevice
from ferhal.protocol import Encoding, FrameMessage, State, StatusMessage, frame


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run(mode: str, url: str, seconds: float) -> dict[str, float]:
    master, slave = os.openpty()
    tty.setraw(slave)
    stop = threading.Event()
    arrivals: list[float] = []
    with ferhal.connect(url, node="stall-link", heartbeat=0) as bus, ferhal.connect(url) as watcher, \
            ferhal.connect(url) as pub:
        bridge = LinkBridge("stall", lambda t, m, r: bus.publish(t, m, qos=1 if r else 0, retain=r))
        runner = LinkRunner(bridge, lambda: SerialDevice(os.ttyname(slave), 115200), stop)
        watcher.subscribe("ferhal/status/stall", lambda _t, m: arrivals.append(time.monotonic())
                          if "tick" in (m.detail or "") else None)
        if mode == "writer":
            bus.subscribe("ferhal/expressions/stall", lambda _t, m: bridge.enqueue(m))
            writer = threading.Thread(target=bridge.write_loop, args=(stop,), daemon=True)
            writer.start()
        else:
            bus.subscribe("ferhal/expressions/stall", lambda _t, m: bridge.deliver(m))
        pump = threading.Thread(target=runner.run, daemon=True)
        pump.start()
        while bridge.device is None:
            time.sleep(0.01)
        big = FrameMessage(width=60, height=60, encoding=Encoding.MONO8, data=bytes(3600), source="cam")
        sent = 0
        end = time.monotonic() + seconds
        start = next_tick = next_pub = time.monotonic()
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_pub:
                pub.publish("ferhal/expressions/stall", big.replace(seq=sent % 2**32))
                next_pub += 0.01
            if now >= next_tick:
                os.write(master, frame(StatusMessage(state=State.ONLINE, detail=f"tick {sent}", source="dev")))
                sent += 1
                next_tick += 0.05
            time.sleep(0.002)
        time.sleep(1.0)  # let what is in flight arrive
        got = len(arrivals)
        marks = [start, *arrivals, max(end, arrivals[-1] if arrivals else end)]
        gaps = [b - a for a, b in zip(marks, marks[1:], strict=False)]  # silences, the run's ends included
        stop.set()
        bridge.queue.close()
        pump.join(timeout=10)
    os.close(master)
    os.close(slave)
    gaps.sort()
    return {"sent": sent, "arrived": got, "p50_ms": 1000 * gaps[len(gaps) // 2],
            "p99_ms": 1000 * gaps[min(len(gaps) - 1, int(0.99 * len(gaps)))], "max_ms": 1000 * gaps[-1],
            "queue_dropped": bridge.queue_dropped, "write_failed": bridge.counts["down_failed"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)  # the write timeouts are expected here
    port = free_port()
    broker = subprocess.Popen([sys.executable, "-m", "ferhal.broker.cli", "--host", "127.0.0.1", "--port",
                               str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 10
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise SystemExit("ferhal-broker did not start") from None
                time.sleep(0.05)
        print("| design | device statuses sent | arrived | gap p50 ms | gap p99 ms | gap max ms | "
              "queue drops | failed writes |")
        print("|---|---|---|---|---|---|---|---|")
        for mode in ("writer", "inline"):
            r = run(mode, f"mqtt://127.0.0.1:{port}", args.seconds)
            print(f"| {mode} | {r['sent']} | {r['arrived']} | {r['p50_ms']:.0f} | {r['p99_ms']:.0f} | "
                  f"{r['max_ms']:.0f} | {r['queue_dropped']} | {r['write_failed']} |", flush=True)
    finally:
        broker.terminate()
        broker.wait(timeout=10)


if __name__ == "__main__":
    main()
