"""Benchmark ferhal-broker against mosquitto and wrapyfi 0.5.0's ZeroMQ pub/sub in the same run.

Run: python bench/broker.py [--messages N] [--publishers P] [--seconds S] [--rounds R] [--quick] [--no-wrapyfi]
(wrapyfi and pyzmq from the `bench` extra). Both brokers and wrapyfi's XPUB/XSUB proxy are started here on free
loopback ports. Throughput: 64-byte payloads, QoS 0 and 1 (wrapyfi: QoS 0 only), fan-out 1 and 10, every
publisher and subscriber in its own process so the load generator is not one Python thread. Latency: protocol v1
expression messages at 200 Hz (send stamp in the message, receive time minus stamp) through bare paho and through
ferhal.bus, while 30 fps of 320x240 JPEG frame messages flow through the same broker; wrapyfi carries the same
content as its JSON NativeObject (bench/wrapyfi_peer.py); a bare TCP socket between the same processes is the floor.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import multiprocessing as mp
import os
import select
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import paho.mqtt.client as mqtt
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, decode, encode, now_us

import ferhal
from ferhal import Expression

PAYLOAD = 64
# Same per-client limits on both brokers, large enough that nothing is dropped: the run measures flow.
INFLIGHT = 100
QUEUED = 1_000_000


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
            "set_tcp_nodelay true\n"  # as ferhal-broker always does; mosquitto's default leaves Nagle on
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


def client(cid: str, nodelay: bool = False) -> mqtt.Client:
    """A bare paho client; ``nodelay`` turns Nagle off on its socket (paho leaves it on, as ferhal.bus did not)."""
    c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=cid, protocol=mqtt.MQTTv311)
    c.max_inflight_messages_set(100)
    c.max_queued_messages_set(0)
    if nodelay:
        c.on_socket_open = _no_delay
    return c


def _no_delay(_c: mqtt.Client, _u: object, sock: Any) -> None:
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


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

PING_HZ = 200
EXPR_TOPIC = "ferhal/expressions/esr9"
FRAME_TOPIC = "ferhal/frames/cam0"


def make_jpeg() -> bytes:
    """A 320x240 JPEG (quality 80) of a noisy gradient: about the size of a camera frame (~16 KB)."""
    y, x = np.mgrid[0:240, 0:320]
    img = np.dstack([(x * 0.8) % 256, y % 256, ((x + y) * 0.5) % 256]).astype(np.int16)
    img += np.random.default_rng(0).integers(-20, 20, img.shape, dtype=np.int16)
    ok, buf = cv2.imencode(".jpg", np.clip(img, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 80])
    assert ok
    return buf.tobytes()


def expression(seq: int) -> ExpressionMessage:
    """A protocol v1 expression message stamped now (the send stamp the receiver subtracts)."""
    return ExpressionMessage(category=Expression.HAPPY, source="esr9", seq=seq % 2**32, stamp=now_us(),
                             confidence=0.875)


def frame_stream(port: int, seconds: float, jpeg: bytes, ready, start) -> None:  # noqa: ANN001
    """30 fps of protocol v1 frame messages carrying the JPEG, through bare paho."""
    c = client(f"frames-{os.getpid()}", nodelay=True)
    c.connect("127.0.0.1", port, keepalive=60)
    c.loop_start()
    ready.wait()
    start.wait()
    t_end = time.monotonic() + seconds
    nxt = time.monotonic()
    seq = 0
    while time.monotonic() < t_end:
        msg = FrameMessage(width=320, height=240, encoding=Encoding.JPEG, data=jpeg, source="cam0", seq=seq)
        c.publish(FRAME_TOPIC, encode(msg), 0)
        seq += 1
        nxt += 1 / 30
        time.sleep(max(0.0, nxt - time.monotonic()))
    c.loop_stop()
    c.disconnect()


def frame_sink(port: int, seconds: float, _jpeg: bytes, ready, start) -> None:  # noqa: ANN001
    c = client(f"fsink-{os.getpid()}", nodelay=True)
    c.connect("127.0.0.1", port, keepalive=60)
    c.subscribe(FRAME_TOPIC, 0)
    c.loop_start()
    ready.wait()
    start.wait()
    time.sleep(seconds + 1)
    c.loop_stop()
    c.disconnect()


def wire_times(pc: mqtt.Client, method: str) -> list[int]:
    """Record when paho's network thread really writes to (``_sock_send``) or first reads from (``_sock_recv``) its
    socket, so the paho hand-offs can be told apart from the broker hop (bench only: wraps a private method)."""
    times: list[int] = []
    inner = getattr(pc, method)

    def wrapped(arg):  # noqa: ANN001, ANN202
        out = inner(arg)
        times.append(time.perf_counter_ns())
        return out

    setattr(pc, method, wrapped)
    return times


def pinger(port: int, kind: str, seconds: float, ready, start, results) -> None:  # noqa: ANN001
    """Expression messages at 200 Hz through ``kind`` (paho, bus or a bare TCP socket); times each publish call
    and, for paho and bus, the hand-off from the publish call to the network thread's socket write."""
    pc = None
    if kind in ("paho", "nagle"):
        pc = c = client(f"ping-{os.getpid()}", nodelay=kind == "paho")
        c.connect("127.0.0.1", port, keepalive=60)
        c.loop_start()

        def send(m: ExpressionMessage) -> None:
            c.publish(EXPR_TOPIC, encode(m), 0)
    elif kind == "bus":
        bus = ferhal.connect(f"mqtt://127.0.0.1:{port}")
        pc = bus._client

        def send(m: ExpressionMessage) -> None:
            bus.publish(EXPR_TOPIC, m)
    else:
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

        def send(m: ExpressionMessage) -> None:
            wire = encode(m)
            s.sendall(bytes([len(wire)]) + wire)
    writes = wire_times(pc, "_sock_send") if pc is not None else []
    calls: list[float] = []
    starts: list[int] = []
    ready.wait()
    start.wait()
    writes.clear()
    t_end = time.monotonic() + seconds
    seq = 0
    while time.monotonic() < t_end:
        m = expression(seq)
        t0 = time.perf_counter_ns()
        send(m)
        calls.append((time.perf_counter_ns() - t0) / 1000)
        starts.append(t0)
        seq += 1
        time.sleep(1 / PING_HZ)
    time.sleep(0.5)
    if kind == "bus":
        bus.close()
    elif kind == "tcp":
        s.close()
    else:
        c.loop_stop()
        c.disconnect()
    handoff: list[float] = []  # publish call start -> the first socket write at or after it
    i = 0
    for t0 in starts:
        while i < len(writes) and writes[i] < t0:
            i += 1
        if i < len(writes):
            handoff.append((writes[i] - t0) / 1000)
    results.put({"publish_us": calls, "tx_handoff_us": handoff})


def receiver(port: int, kind: str, seconds: float, ready, start, results, listening=None) -> None:  # noqa: ANN001
    """Receive the expressions; latency = receive time - the message's send stamp (µs), after decoding it.

    For paho and bus it also records the hand-off from the network thread's first socket read of a message
    to the callback that gets it (packet parsing, dispatch and, for bus, decoding)."""
    lat: list[float] = []
    decode_us: list[float] = []
    rx: list[float] = []
    reads: list[int] = []

    def handed(t_ns: int) -> None:
        if reads:
            rx.append((t_ns - reads[0]) / 1000)
        reads.clear()

    if kind in ("paho", "nagle"):

        def on_message(_c, _u, m) -> None:  # noqa: ANN001
            t = now_us()
            t0 = time.perf_counter_ns()
            handed(t0)
            msg = decode(m.payload)
            decode_us.append((time.perf_counter_ns() - t0) / 1000)
            lat.append(t - msg.stamp)

        c = client(f"lat-{os.getpid()}", nodelay=kind == "paho")
        c.on_message = on_message
        c.connect("127.0.0.1", port, keepalive=60)
        c.subscribe(EXPR_TOPIC, 0)
        reads = wire_times(c, "_sock_recv")
        c.loop_start()
        time.sleep(0.3)  # SUBACK settles (bench only)
    elif kind == "bus":

        def on_expression(_t: str, msg: ExpressionMessage) -> None:
            lat.append(now_us() - msg.stamp)
            handed(time.perf_counter_ns())

        bus = ferhal.connect(f"mqtt://127.0.0.1:{port}")
        reads = wire_times(bus._client, "_sock_recv")
        bus.subscribe(EXPR_TOPIC, on_expression)  # waits for SUBACK
    ready.wait()
    start.wait()
    reads.clear()
    end = time.monotonic() + seconds + 1
    if kind == "tcp":
        conn, _ = listening.accept()
        conn.settimeout(0.2)
        buf = b""
        while time.monotonic() < end:
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                continue
            if not chunk:
                break
            t = now_us()
            buf += chunk
            while buf and len(buf) > buf[0]:
                n = buf[0]
                lat.append(t - decode(buf[1 : 1 + n]).stamp)
                buf = buf[1 + n :]
        conn.close()
    else:
        time.sleep(max(0.0, end - time.monotonic()))
        if kind == "bus":
            bus.close()
        else:
            c.loop_stop()
            c.disconnect()
    results.put({"latency_us": lat, "decode_us": decode_us, "rx_handoff_us": rx})


def latency_mqtt(port: int, kind: str, seconds: float, jpeg: bytes) -> dict[str, list[float]]:
    """Expression latency through ``kind`` while 30 fps JPEG frames flow through the broker on ``port``.

    kind "tcp": the expressions skip the broker and go straight from the pinger's socket to the receiver's
    (one loopback TCP hop between two Python processes: the floor under the broker hop).
    """
    ctx = mp.get_context("fork")
    ready = ctx.Barrier(5)
    start = ctx.Barrier(5)
    results = ctx.Queue()
    listening = None
    target = port
    if kind == "tcp":
        listening = socket.create_server(("127.0.0.1", 0))
        target = listening.getsockname()[1]
    procs = [ctx.Process(target=f, args=(port, seconds, jpeg, ready, start)) for f in (frame_stream, frame_sink)]
    procs.append(ctx.Process(target=receiver, args=(target, kind, seconds, ready, start, results, listening)))
    procs.append(ctx.Process(target=pinger, args=(target, kind, seconds, ready, start, results)))
    for p in procs:
        p.start()
    ready.wait(30)
    start.wait(30)
    out: dict[str, list[float]] = {}
    for _ in range(2):
        out.update(results.get(timeout=seconds + 60))
    for p in procs:
        p.join(30)
    if listening is not None:
        listening.close()
    return out


# --- wrapyfi 0.5.0 over ZeroMQ (its roles live in bench/wrapyfi_peer.py) -----------------------------

PEER = Path(__file__).with_name("wrapyfi_peer.py")


def role(p: subprocess.Popen[str]) -> str:
    """The wrapyfi role a peer process runs (its command line is [python, PEER, role, ...])."""
    return str(p.args[2])  # type: ignore[index]


class Wrapyfi:
    """wrapyfi's ZeroMQ pub/sub: one proxy process (XPUB/XSUB) for the run, and role processes per case."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.pub_port, self.sub_port = free_port(), free_port()
        self.jpeg = tmp / "frame.jpg"
        self.proxy = self._spawn("proxy", [])
        self._ready([self.proxy], 30)

    def _spawn(self, role: str, extra: list[str]) -> subprocess.Popen[str]:
        cmd = [sys.executable, str(PEER), role, "--pub-port", str(self.pub_port), "--sub-port", str(self.sub_port)]
        log = open(self.tmp / f"wrapyfi-{role}.log", "a")  # noqa: SIM115 (closed with the process's pipe)
        return subprocess.Popen(cmd + extra, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, text=True)

    @staticmethod
    def _line(p: subprocess.Popen[str], timeout: float) -> str:
        assert p.stdout is not None
        r, _, _ = select.select([p.stdout], [], [], timeout)
        if not r:
            raise RuntimeError(f"wrapyfi role {role(p)} said nothing for {timeout} s")
        line = p.stdout.readline()
        if not line:
            raise RuntimeError(f"wrapyfi role {role(p)} exited with {p.wait(5)}")
        return line.strip()

    def _ready(self, procs: list[subprocess.Popen[str]], timeout: float) -> None:
        for p in procs:
            if (line := self._line(p, timeout)) != "ready":
                raise RuntimeError(f"wrapyfi role {role(p)}: {line}")

    def run(self, roles: list[tuple[str, list[str]]], timeout: float) -> list[dict]:
        procs = [self._spawn(role, extra) for role, extra in roles]
        try:
            self._ready(procs, 30)
            time.sleep(0.5)  # subscriptions travel listener -> XPUB -> proxy -> XSUB -> publishers (slow joiner)
            for p in procs:
                assert p.stdin is not None
                p.stdin.write("go\n")
                p.stdin.flush()
            out = [json.loads(self._line(p, timeout)) for p in procs]
            for r in out:
                if "error" in r:
                    raise RuntimeError(f"wrapyfi: {r['error']}")
            return out
        finally:
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)

    def throughput(self, fanout: int, publishers: int, per_pub: int) -> tuple[float, float, float]:
        """(delivered messages/s, fraction delivered, proxy CPU µs per delivered message)."""
        topic = f"/bench/t/{time.monotonic_ns()}/"
        expected = per_pub * publishers
        roles = [("tsub", ["--topic", topic, "--count", str(expected)])] * fanout
        roles += [("tpub", ["--topic", topic, "--count", str(per_pub)])] * publishers
        cpu0 = cpu_seconds(self.proxy.pid)
        out = self.run(roles, 200)
        subs = [r for r in out if "n" in r and r["n"]]
        got = sum(r["n"] for r in subs)
        if not got:
            return 0.0, 0.0, 0.0
        rate = got / max(max(r["last"] for r in subs) - min(r["first"] for r in subs), 1e-9)
        return rate, got / (expected * fanout), (cpu_seconds(self.proxy.pid) - cpu0) / got * 1e6

    def latency(self, seconds: float, jpeg: bytes) -> dict[str, list[float]]:
        self.jpeg.write_bytes(jpeg)
        s = ["--seconds", str(seconds)]
        frames = ["--topic", "/bench/frames", "--jpeg", str(self.jpeg)]
        out = self.run([("frames", s + frames), ("sink", s + frames), ("receiver", s), ("pinger", s)], seconds + 60)
        if out[1]["received"] < 0.9 * out[0]["sent"]:
            print(f"wrapyfi: only {out[1]['received']} of {out[0]['sent']} frames arrived", file=sys.stderr)
        return {"latency_us": out[2]["latency_us"], "publish_us": out[3]["publish_us"]}

    def close(self) -> None:
        assert self.proxy.stdin is not None
        self.proxy.stdin.close()
        try:
            self.proxy.wait(5)
        except subprocess.TimeoutExpired:
            self.proxy.kill()
            self.proxy.wait(5)


# --- the run ------------------------------------------------------------------------------------------


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, int(round(q * len(s))) - 1))] if s else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--messages", type=int, default=20000, help="messages per publisher (QoS 0, fan-out 1)")
    ap.add_argument("--publishers", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each latency run")
    ap.add_argument("--rounds", type=int, default=2, help="repeat each case, peers interleaved; report medians")
    ap.add_argument("--no-wrapyfi", action="store_true")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.messages, args.seconds, args.rounds = 3000, 2.0, 1
    t_start = time.monotonic()
    have_wrapyfi = not args.no_wrapyfi and importlib.util.find_spec("wrapyfi") and importlib.util.find_spec("zmq")
    if not args.no_wrapyfi and not have_wrapyfi:
        print("wrapyfi or pyzmq not installed (pip install 'ferhal[bench]'): wrapyfi columns skipped", file=sys.stderr)
    jpeg = make_jpeg()
    peers = ["ferhal", "mosquitto"] + (["wrapyfi"] if have_wrapyfi else [])
    cases = [(q, f) for q in (0, 1) for f in (1, 10)]
    lat_cases = [("ferhal", "paho"), ("mosquitto", "paho"), ("ferhal", "bus"), ("mosquitto", "bus"),
                 ("ferhal", "tcp"), ("ferhal", "nagle")] + ([("wrapyfi", "wrapyfi")] if have_wrapyfi else [])
    tput: dict[tuple[str, str], list[tuple[float, float, float]]] = {}
    lat: dict[tuple[str, str], list[dict[str, list[float]]]] = {}
    with tempfile.TemporaryDirectory() as td:
        started = {name: start_broker(name, Path(td)) for name in ("ferhal", "mosquitto")}
        wrapyfi = Wrapyfi(Path(td)) if have_wrapyfi else None
        try:
            for rnd in range(args.rounds):
                order = peers if rnd % 2 == 0 else peers[::-1]  # interleave against drift in machine load
                for qos, fanout in cases:
                    per_pub = args.messages if qos == 0 else args.messages // 4
                    if fanout == 10:
                        per_pub //= 5
                    for name in order:
                        if name == "wrapyfi":
                            if qos or wrapyfi is None:
                                continue  # ZeroMQ pub/sub has no acknowledged delivery: QoS 0 only
                            rate, frac, us_per_msg = wrapyfi.throughput(fanout, args.publishers, per_pub)
                        else:
                            proc, port = started[name]
                            cpu0 = cpu_seconds(proc.pid)
                            rate, frac = throughput(port, qos, fanout, args.publishers, per_pub)
                            delivered = frac * per_pub * args.publishers * fanout
                            us_per_msg = (cpu_seconds(proc.pid) - cpu0) / max(delivered, 1) * 1e6
                        tput.setdefault((name, f"qos{qos} fan-out {fanout}"), []).append((rate, frac, us_per_msg))
                        print(
                            f"round {rnd} {name:10s} QoS {qos} fan-out {fanout:2d}: {rate:9.0f} msg/s "
                            f"delivered ({frac:.1%} of sent), broker CPU {us_per_msg:.1f} us/msg",
                            flush=True,
                        )
                for name, kind in lat_cases if rnd % 2 == 0 else lat_cases[::-1]:
                    if name == "wrapyfi":
                        r = wrapyfi.latency(args.seconds, jpeg)  # type: ignore[union-attr]
                    else:
                        r = latency_mqtt(started[name][1], kind, args.seconds, jpeg)
                    lat.setdefault((name, kind), []).append(r)
                    la, pc = r["latency_us"], r["publish_us"]
                    print(
                        f"round {rnd} {name:10s} {kind:7s} expression latency beside 30 fps JPEG: p50 "
                        f"{pct(la, .5) / 1e3:.3f} ms  p99 {pct(la, .99) / 1e3:.3f} ms  (n={len(la)}); "
                        f"publish call p50 {pct(pc, .5):.0f} us p99 {pct(pc, .99):.0f} us",
                        flush=True,
                    )
        finally:
            if wrapyfi is not None:
                wrapyfi.close()
            for proc, _port in started.values():
                proc.terminate()
                proc.wait(10)

    def tmed(name: str, case: str, i: int) -> float | None:
        runs = tput.get((name, case))
        return statistics.median(r[i] for r in runs) if runs else None

    def lmed(name: str, kind: str, key: str, q: float) -> float | None:
        runs = [pct(r[key], q) for r in lat.get((name, kind), []) if r.get(key)]
        return statistics.median(runs) if runs else None

    def fmt(v: float | None, spec: str) -> str:
        return "–" if v is None else format(v, spec)

    def ratio(a: float | None, b: float | None) -> str:
        return "–" if a is None or b is None or not b else f"{a / b:.2f}"

    print(f"\nmedians of {args.rounds} round(s); {args.publishers} publisher processes; payload {PAYLOAD} B; "
          f"frames {len(jpeg)} B JPEG 320x240 at 30 fps; expressions {len(encode(expression(0)))} B at {PING_HZ} Hz")
    print("| case | ferhal-broker | mosquitto | wrapyfi ZeroMQ | ferhal / mosquitto | ferhal / wrapyfi |")
    print("|---|---|---|---|---|---|")
    for i, what, spec in ((0, "msg/s delivered", ",.0f"), (2, "broker CPU µs per delivered msg", ".1f")):
        for qos, fanout in cases:
            k = f"qos{qos} fan-out {fanout}"
            f, m, w = tmed("ferhal", k, i), tmed("mosquitto", k, i), tmed("wrapyfi", k, i)
            lost = min((r[1] for name in peers for r in tput.get((name, k), [])), default=1.0)
            note = "" if lost >= 0.999 or i else f" (min delivered {lost:.1%})"
            print(f"| {what}, QoS {qos}, fan-out {fanout}{note} | {fmt(f, spec)} | {fmt(m, spec)} | {fmt(w, spec)} "
                  f"| {ratio(f, m)} | {ratio(f, w)} |")
    w50, w99 = lmed("wrapyfi", "wrapyfi", "latency_us", .5), lmed("wrapyfi", "wrapyfi", "latency_us", .99)
    for kind, label in (("paho", "bare paho"), ("bus", "ferhal.bus")):  # paho with TCP_NODELAY, like ferhal.bus
        for q, qn, w in ((.5, "p50", w50), (.99, "p99", w99)):
            f, m = lmed("ferhal", kind, "latency_us", q), lmed("mosquitto", kind, "latency_us", q)
            f, m, w_ = (None if v is None else v / 1e3 for v in (f, m, w))
            print(f"| expression latency {qn} (ms), {label} | {fmt(f, '.3f')} | {fmt(m, '.3f')} | {fmt(w_, '.3f')} "
                  f"| {ratio(f, m)} | {ratio(f, w_)} |")
    print("\nwhere the time goes (µs, p50 unless marked; medians over rounds). tx = publish call start -> the network"
          " thread's socket write; rx = first socket read of the message -> its callback; wire = latency - tx - rx"
          " (kernel, broker, wake-ups)")
    cols = (("publish_us", .5), ("publish_us", .99), ("tx_handoff_us", .5), ("tx_handoff_us", .99),
            ("rx_handoff_us", .5), ("rx_handoff_us", .99), ("latency_us", .5), ("latency_us", .99))
    print("| path | publish call | publish call p99 | tx | tx p99 | rx | rx p99 | latency | latency p99 | wire "
          "| receiver decode |\n|---|---|---|---|---|---|---|---|---|---|---|")
    for name, kind in lat_cases:
        label = {
            "tcp": "bare TCP socket, no broker (floor)",
            "wrapyfi": "wrapyfi ZeroMQ via its proxy",
            "nagle": "ferhal-broker, bare paho with Nagle on (paho's default)",
            "paho": f"{'ferhal-broker' if name == 'ferhal' else name}, bare paho (TCP_NODELAY)",
            "bus": f"{'ferhal-broker' if name == 'ferhal' else name}, ferhal.bus",
        }[kind]
        v = [lmed(name, kind, key, q) for key, q in cols]
        tx, rx, total = v[2], v[4], v[6]
        wire = total - tx - rx if total is not None and tx is not None and rx is not None else None
        cells = [fmt(x, ".0f") for x in v] + [fmt(wire, ".0f"), fmt(lmed(name, kind, "decode_us", .5), ".1f")]
        print(f"| {label} | " + " | ".join(cells) + " |")
    print(f"\nwhole run {time.monotonic() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
