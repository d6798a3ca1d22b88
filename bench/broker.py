"""Benchmark ferhal-broker against mosquitto in the same run: throughput and latency under a frame stream.

Run: python bench/broker.py [--messages N] [--publishers P] [--quick]
Both brokers are started here on free loopback ports. Clients are bare paho-mqtt (MQTTv311), every
publisher and subscriber in its own process so the load generator is not one Python thread.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import shutil
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import paho.mqtt.client as mqtt

PAYLOAD = 64
# Same per-client limits on both brokers, large enough that nothing is dropped: the run measures flow.
INFLIGHT = 100
QUEUED = 1_000_000
FRAME = 15_000


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, proc: subprocess.Popen[bytes]) -> None:
    end = time.monotonic() + 15
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise SystemExit(f"broker exited with {proc.returncode}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return
        except OSError:
            time.sleep(0.05)
    raise SystemExit(f"broker not listening on {port}")


def start_broker(name: str, tmp: Path) -> tuple[subprocess.Popen[bytes], int]:
    port = free_port()
    if name == "mosquitto":
        conf = tmp / "mosquitto.conf"
        conf.write_text(
            f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
            f"max_inflight_messages {INFLIGHT}\nmax_queued_messages {QUEUED}\n"
        )
        cmd = [shutil.which("mosquitto") or "/usr/sbin/mosquitto", "-c", str(conf)]
    else:
        script = Path(sys.executable).with_name("ferhal-broker")
        cmd = [str(script)] if script.exists() else [sys.executable, "-m", "ferhal.broker.cli"]
        conf = tmp / "ferhal.toml"
        conf.write_text(f"[limits]\nmax_inflight = {INFLIGHT}\nmax_queued_messages = {QUEUED}\n")
        cmd += ["--port", str(port), "-q", "--config", str(conf)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_port(port, proc)
    return proc, port


def client(cid: str) -> mqtt.Client:
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=cid, protocol=mqtt.MQTTv311)
    c.max_inflight_messages_set(100)
    c.max_queued_messages_set(0)
    return c


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# --- throughput -----------------------------------------------------------------------------------


def subscriber(port: int, topic: str, qos: int, expected: int, ready, start, results) -> None:  # noqa: ANN001
    n = 0
    first = last = 0.0

    def on_message(_c, _u, _m) -> None:  # noqa: ANN001
        nonlocal n, first, last
        now = time.monotonic()
        if not n:
            first = now
        n += 1
        last = now

    c = client(f"sub-{os.getpid()}")
    c.on_message = on_message
    c.connect("127.0.0.1", port, keepalive=60)
    c.subscribe(topic, qos)
    c.loop_start()
    time.sleep(0.3)  # SUBACK settles (bench only: tests poll instead)
    ready.wait()
    start.wait()
    deadline = time.monotonic() + 120
    quiet = 0.0
    prev = -1
    while n < expected and time.monotonic() < deadline:
        time.sleep(0.05)
        if n == prev:
            quiet += 0.05
            if quiet > 3.0:  # QoS 0 may be dropped: stop when nothing came for 3 s
                break
        else:
            quiet = 0.0
            prev = n
    c.loop_stop()
    c.disconnect()
    results.put((n, first, last))


def publisher(port: int, topic: str, qos: int, count: int, ready, start, results) -> None:  # noqa: ANN001
    c = client(f"pub-{os.getpid()}")
    c.connect("127.0.0.1", port, keepalive=60)
    c.loop_start()
    payload = b"x" * PAYLOAD
    ready.wait()
    start.wait()
    t0 = time.monotonic()
    info = None
    for _ in range(count):
        info = c.publish(topic, payload, qos)
    if info is not None:
        info.wait_for_publish(120)
    while c.want_write():
        time.sleep(0.01)
    results.put(("pub", time.monotonic() - t0))
    time.sleep(0.5)
    c.loop_stop()
    c.disconnect()


def throughput(port: int, qos: int, fanout: int, publishers: int, per_pub: int) -> tuple[float, float]:
    """Return (delivered messages/s, fraction delivered)."""
    ctx = mp.get_context("fork")
    ready = ctx.Barrier(fanout + publishers + 1)
    start = ctx.Barrier(fanout + publishers + 1)
    results = ctx.Queue()
    topic = f"bench/{qos}/{fanout}/{time.monotonic_ns()}"
    expected = per_pub * publishers
    procs = [
        ctx.Process(target=subscriber, args=(port, topic, qos, expected, ready, start, results)) for _ in range(fanout)
    ]
    procs += [
        ctx.Process(target=publisher, args=(port, topic, qos, per_pub, ready, start, results))
        for _ in range(publishers)
    ]
    for p in procs:
        p.start()
    ready.wait()
    start.wait()
    subs = []
    for _ in range(len(procs)):
        r = results.get(timeout=200)
        if r[0] != "pub":
            subs.append(r)
    for p in procs:
        p.join(30)
    got = sum(n for n, _, _ in subs)
    first = min(f for n, f, _ in subs if n)
    last = max(la for n, _, la in subs if n)
    return got / max(last - first, 1e-9), got / (expected * fanout)


# --- latency under a frame stream -----------------------------------------------------------------


def frame_stream(port: int, seconds: float, ready, start) -> None:  # noqa: ANN001
    c = client(f"frames-{os.getpid()}")
    c.connect("127.0.0.1", port, keepalive=60)
    c.loop_start()
    frame = os.urandom(FRAME)
    ready.wait()
    start.wait()
    t_end = time.monotonic() + seconds
    nxt = time.monotonic()
    while time.monotonic() < t_end:
        c.publish("bench/frames", frame, 0)
        nxt += 1 / 30
        time.sleep(max(0.0, nxt - time.monotonic()))
    c.loop_stop()
    c.disconnect()


def frame_sink(port: int, seconds: float, ready, start) -> None:  # noqa: ANN001
    c = client(f"fsink-{os.getpid()}")
    c.connect("127.0.0.1", port, keepalive=60)
    c.subscribe("bench/frames", 0)
    c.loop_start()
    ready.wait()
    start.wait()
    time.sleep(seconds + 1)
    c.loop_stop()
    c.disconnect()


def pinger(port: int, seconds: float, ready, start) -> None:  # noqa: ANN001
    c = client(f"ping-{os.getpid()}")
    c.connect("127.0.0.1", port, keepalive=60)
    c.loop_start()
    ready.wait()
    start.wait()
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        c.publish("bench/ping", struct.pack("!q", time.monotonic_ns()), 0)
        time.sleep(0.005)
    c.loop_stop()
    c.disconnect()


def latency(port: int, seconds: float) -> tuple[float, float, int]:
    """p50/p99 publish-to-deliver latency (ms) of small messages while 30 fps x 15 KB frames flow."""
    ctx = mp.get_context("fork")
    ready = ctx.Barrier(4)
    start = ctx.Barrier(4)
    lat: list[float] = []

    def on_message(_c, _u, m) -> None:  # noqa: ANN001
        lat.append((time.monotonic_ns() - struct.unpack("!q", m.payload)[0]) / 1e6)

    c = client("lat-sub")
    c.on_message = on_message
    c.connect("127.0.0.1", port, keepalive=60)
    c.subscribe("bench/ping", 0)
    c.loop_start()
    time.sleep(0.3)
    procs = [ctx.Process(target=f, args=(port, seconds, ready, start)) for f in (frame_stream, frame_sink, pinger)]
    for p in procs:
        p.start()
    ready.wait()
    start.wait()
    for p in procs:
        p.join(seconds + 30)
    time.sleep(0.5)
    c.loop_stop()
    c.disconnect()
    lat.sort()
    return statistics.median(lat), lat[int(len(lat) * 0.99) - 1], len(lat)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--messages", type=int, default=20000, help="messages per publisher (QoS 0)")
    ap.add_argument("--publishers", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=8.0, help="latency run length")
    ap.add_argument("--rounds", type=int, default=3, help="repeat each case, brokers interleaved; report medians")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.messages, args.seconds, args.rounds = 3000, 3.0, 1
    brokers = ["ferhal", "mosquitto"]
    cases = [(q, f) for q in (0, 1) for f in (1, 10)]
    runs: dict[tuple[str, str], list[tuple[float, ...]]] = {}
    with tempfile.TemporaryDirectory() as td:
        started = {name: start_broker(name, Path(td)) for name in brokers}
        try:
            for rnd in range(args.rounds):
                order = brokers if rnd % 2 == 0 else brokers[::-1]  # interleave against drift in machine load
                for qos, fanout in cases:
                    per_pub = args.messages if qos == 0 else args.messages // 4
                    if fanout == 10:
                        per_pub //= 5
                    for name in order:
                        proc, port = started[name]
                        cpu0 = cpu_seconds(proc.pid)
                        rate, frac = throughput(port, qos, fanout, args.publishers, per_pub)
                        delivered = frac * per_pub * args.publishers * fanout
                        us_per_msg = (cpu_seconds(proc.pid) - cpu0) / max(delivered, 1) * 1e6
                        runs.setdefault((name, f"qos{qos} fan-out {fanout}"), []).append((rate, frac, us_per_msg))
                        print(
                            f"round {rnd} {name:10s} QoS {qos} fan-out {fanout:2d}: {rate:9.0f} msg/s "
                            f"delivered ({frac:.1%} of sent), broker CPU {us_per_msg:.1f} us/msg",
                            flush=True,
                        )
                for name in order:
                    p50, p99, n = latency(started[name][1], args.seconds)
                    runs.setdefault((name, "latency"), []).append((p50, p99, n))
                    print(
                        f"round {rnd} {name:10s} latency under 30 fps x 15 KB: p50 {p50:.2f} ms  "
                        f"p99 {p99:.2f} ms  (n={n})",
                        flush=True,
                    )
        finally:
            for proc, _port in started.values():
                proc.terminate()
                proc.wait(10)

    def med(name: str, case: str, i: int) -> float:
        return statistics.median(r[i] for r in runs[(name, case)])

    print(f"\nmedians of {args.rounds} round(s); {args.publishers} publisher processes; payload {PAYLOAD} B")
    print("| case | ferhal-broker | mosquitto | ferhal / mosquitto |\n|---|---|---|---|")
    for qos, fanout in cases:
        k = f"qos{qos} fan-out {fanout}"
        f, m = med("ferhal", k, 0), med("mosquitto", k, 0)
        lost = min(r[1] for name in brokers for r in runs[(name, k)])
        print(
            f"| msg/s delivered, QoS {qos}, fan-out {fanout} | {f:.0f} | {m:.0f} | {f / m:.2f} |"
            + ("" if lost >= 1 else f" (min delivered {lost:.1%})")
        )
    for qos, fanout in cases:
        k = f"qos{qos} fan-out {fanout}"
        f, m = med("ferhal", k, 2), med("mosquitto", k, 2)
        print(f"| broker CPU per delivered msg (us), QoS {qos}, fan-out {fanout} | {f:.1f} | {m:.1f} | {f / m:.2f} |")
    for i, label in ((0, "p50"), (1, "p99")):
        f, m = med("ferhal", "latency", i), med("mosquitto", "latency", i)
        print(f"| latency {label} (ms), small msgs beside 30 fps x 15 KB | {f:.2f} | {m:.2f} | {f / m:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
