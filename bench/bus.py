"""Bus throughput and latency: ferhal.bus against raw paho-mqtt and wrapyfi 0.5.0's MQTT middleware.

All three go through the same mosquitto on loopback, started here on a free port. ferhal.bus
carries protocol v1 messages (encoded, decoded, validated); raw paho carries the same bytes with
no codec and no client layer (the floor); wrapyfi carries the same content as its JSON
NativeObject (the reference middleware; run in a subprocess: it is a per-process singleton).

    python bench/bus.py [--rounds 3] [--count 5000]
"""

from __future__ import annotations

import argparse
import getpass
import json
import os
import queue
import socket
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

import ferhal
from ferhal import Expression
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, encode

JPEG = b"\xff\xd8\xff\xe0" + os.urandom(20_000)  # a 320x240 JPEG's size; content does not matter here


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_mosquitto(workdir: Path) -> tuple[subprocess.Popen[bytes], int]:
    port = free_port()
    conf = workdir / "mosquitto.conf"
    # max_queued_messages 0: no QoS 0 drops for a subscriber that falls behind during a burst
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
                    f"max_queued_messages 0\nuser {getpass.getuser()}\n")
    proc = subprocess.Popen(["/usr/sbin/mosquitto", "-c", str(conf)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return proc, port
        except OSError:
            time.sleep(0.05)
    proc.kill()
    raise SystemExit("mosquitto did not start")


# ------------------------------------------------------------------------------------ ferhal

def ferhal_throughput(url: str, messages: list, timeout: float = 60) -> float:
    """Messages per second from the first publish to the last decoded message taken from the queue."""
    n = len(messages)
    with ferhal.connect(url) as sub, ferhal.connect(url) as pub:
        stream = sub.messages("bench/t", maxsize=n + 10)
        t0 = time.perf_counter()
        for m in messages:
            pub.publish("bench/t", m)
        for _ in range(n):
            if stream.get(timeout=timeout) is None:
                raise RuntimeError("ferhal: messages lost")
        return n / (time.perf_counter() - t0)


def ferhal_rtt(url: str, message, rounds: int) -> float:
    """Median round trip (µs): publish, an echo node republishes, wait for it."""
    with ferhal.connect(url) as a, ferhal.connect(url) as b:
        b.subscribe("bench/ping", lambda t, m: b.publish("bench/pong", m))
        pong = a.messages("bench/pong")
        times = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            a.publish("bench/ping", message)
            if pong.get(timeout=10) is None:
                raise RuntimeError("ferhal: pong lost")
            times.append(time.perf_counter() - t0)
        return statistics.median(times) * 1e6


# ------------------------------------------------------------------------------------ paho

def _paho(port: int, on_message=None) -> mqtt.Client:
    c = mqtt.Client(callback_api_version=CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv311)
    ready = threading.Event()
    c.on_connect = lambda *a: ready.set()
    if on_message is not None:
        c.on_message = on_message
    c.connect("127.0.0.1", port)
    c.loop_start()
    ready.wait(10)
    return c


def _paho_subscribe(c: mqtt.Client, topic: str) -> None:
    acked = threading.Event()
    c.on_subscribe = lambda *a: acked.set()
    c.subscribe(topic)
    acked.wait(10)


def _paho_close(*clients: mqtt.Client) -> None:
    for c in clients:
        c.disconnect()
        c.loop_stop()


def paho_throughput(port: int, payloads: list[bytes], timeout: float = 60) -> float:
    n = len(payloads)
    q: queue.Queue[bytes] = queue.Queue()
    sub = _paho(port, lambda c, u, m: q.put(m.payload))
    _paho_subscribe(sub, "bench/t")
    pub = _paho(port)
    t0 = time.perf_counter()
    for p in payloads:
        pub.publish("bench/t", p)
    for _ in range(n):
        q.get(timeout=timeout)
    rate = n / (time.perf_counter() - t0)
    _paho_close(pub, sub)
    return rate


def paho_rtt(port: int, payload: bytes, rounds: int) -> float:
    q: queue.Queue[bytes] = queue.Queue()
    b = _paho(port)
    b.on_message = lambda c, u, m: c.publish("bench/pong", m.payload)
    _paho_subscribe(b, "bench/ping")
    a = _paho(port, lambda c, u, m: q.put(m.payload))
    _paho_subscribe(a, "bench/pong")
    times = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        a.publish("bench/ping", payload)
        q.get(timeout=10)
        times.append(time.perf_counter() - t0)
    _paho_close(a, b)
    return statistics.median(times) * 1e6


# ------------------------------------------------------------------------------------ wrapyfi

WRAPYFI = textwrap.dedent(
    """
    import json, os, statistics, sys, threading, time
    import numpy as np
    from wrapyfi.publishers.mqtt import MqttNativeObjectPublisher
    from wrapyfi.listeners.mqtt import MqttNativeObjectListener
    case, n, rounds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    pub = MqttNativeObjectPublisher("p", "/bench/t", should_wait=False)
    lis = MqttNativeObjectListener("l", "/bench/t", should_wait=True)
    assert pub.establish(repeats=10) and lis.establish(repeats=10)
    time.sleep(0.5)
    if case == "expression":
        objs = [{"category": 1, "source": "esr9", "seq": i, "stamp": 1700000000000000 + i,
                 "confidence": 0.875} for i in range(n)]
    else:
        data = np.frombuffer(bytes.fromhex(sys.stdin.read().strip()), dtype=np.uint8)
        objs = [{"width": 320, "height": 240, "encoding": "jpeg", "source": "cam0", "seq": i,
                 "stamp": 1700000000000000 + i, "data": data} for i in range(n)]
    got = []
    t = threading.Thread(target=lambda: [got.append(lis.listen()) for _ in range(n)], daemon=True)
    t.start()
    t0 = time.perf_counter()
    for o in objs:
        pub.publish(o)
    t.join(120)
    rate = len(got) / (time.perf_counter() - t0)
    print(json.dumps({"rate": rate, "got": len(got)}), flush=True)
    os._exit(0)  # wrapyfi 0.5.0's on_disconnect has paho 1's signature and raises at exit
    """
)


def wrapyfi_throughput(port: int, case: str, n: int) -> float | None:
    env = dict(os.environ, WRAPYFI_MQTT_BROKER_ADDRESS="127.0.0.1", WRAPYFI_MQTT_BROKER_PORT=str(port))
    try:
        proc = subprocess.run([sys.executable, "-c", WRAPYFI, case, str(n), "0"], env=env, text=True,
                              input=JPEG.hex(), capture_output=True, timeout=300)
    except subprocess.TimeoutExpired:
        return None
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            result = json.loads(line)
            return float(result["rate"]) if result["got"] == n else None
    print(f"wrapyfi failed: {proc.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
    return None


# ------------------------------------------------------------------------------------ main

def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; medians are reported")
    ap.add_argument("--count", type=int, default=5000, help="expressions per throughput run")
    ap.add_argument("--frames", type=int, default=1000, help="frames per throughput run")
    ap.add_argument("--pings", type=int, default=300, help="round trips per latency run")
    ap.add_argument("--no-wrapyfi", action="store_true")
    args = ap.parse_args()
    try:
        import wrapyfi  # noqa: F401
        have_wrapyfi = not args.no_wrapyfi
    except ImportError:
        have_wrapyfi = False

    expr = [ExpressionMessage(category=Expression.HAPPY, source="esr9", seq=i, stamp=1_700_000_000_000_000 + i,
                              confidence=0.875) for i in range(args.count)]
    frames = [FrameMessage(width=320, height=240, encoding=Encoding.JPEG, data=JPEG, source="cam0", seq=i,
                           stamp=1_700_000_000_000_000 + i) for i in range(args.frames)]
    expr_bytes = [encode(m) for m in expr]
    frame_bytes = [encode(m) for m in frames]

    results: dict[str, list[float]] = {}

    def add(key: str, value: float | None) -> None:
        if value is not None:
            results.setdefault(key, []).append(value)

    with tempfile.TemporaryDirectory() as tmp:
        broker, port = start_mosquitto(Path(tmp))
        url = f"mqtt://127.0.0.1:{port}"
        try:
            for r in range(args.rounds):
                print(f"round {r + 1}/{args.rounds}", file=sys.stderr)
                add("expr ferhal", ferhal_throughput(url, expr))
                add("expr paho", paho_throughput(port, expr_bytes))
                add("frame ferhal", ferhal_throughput(url, frames))
                add("frame paho", paho_throughput(port, frame_bytes))
                add("rtt ferhal", ferhal_rtt(url, expr[0], args.pings))
                add("rtt paho", paho_rtt(port, expr_bytes[0], args.pings))
                if have_wrapyfi:
                    add("expr wrapyfi", wrapyfi_throughput(port, "expression", args.count))
                    add("frame wrapyfi", wrapyfi_throughput(port, "frame", args.frames))
        finally:
            broker.terminate()
            broker.wait(timeout=10)

    med = {k: statistics.median(v) for k, v in results.items()}

    def ratio(a: str, b: str, invert: bool = False) -> str:
        if a not in med or b not in med:
            return "–"
        x = med[b] / med[a] if invert else med[a] / med[b]
        return f"{x:.2f}×"

    print(f"\nmosquitto on loopback, medians of {args.rounds} interleaved rounds")
    print("| case | ferhal.bus | raw paho | ferhal/paho | wrapyfi 0.5.0 | ferhal/wrapyfi |")
    print("|---|---|---|---|---|---|")
    for case, label, unit in (("expr", f"expression throughput ({args.count})", "msg/s"),
                              ("frame", f"20 KB JPEG frame throughput ({args.frames})", "msg/s")):
        f, p, w = med.get(f"{case} ferhal"), med.get(f"{case} paho"), med.get(f"{case} wrapyfi")
        print(f"| {label} | {f:,.0f} {unit} | {p:,.0f} {unit} | {ratio(f'{case} ferhal', f'{case} paho')} | "
              f"{f'{w:,.0f} {unit}' if w else '–'} | {ratio(f'{case} ferhal', f'{case} wrapyfi')} |")
    f, p = med["rtt ferhal"], med["rtt paho"]
    print(f"| expression round trip ({args.pings}, median) | {f:,.0f} µs | {p:,.0f} µs | "
          f"{ratio('rtt ferhal', 'rtt paho')} (time) | – | – |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
