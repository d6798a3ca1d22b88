"""Benchmark ferhal-broker against mosquitto 2.0.11 (set_tcp_nodelay true) in the same run.

Run: python bench/broker.py [--messages N] [--seconds S] [--rounds R] [--quick] [--no-wrapyfi]
Every broker is started here on a free loopback port: ferhal-broker without persistence, with
persistence `interval` and `sync`; mosquitto without and with `persistence true`.

Throughput load generators: raw-socket MQTT clients (this file's raw_publisher / raw_subscriber), each
its own process: pre-encoded PUBLISH packets in 256 KiB writes, subscribers counting bytes and answering
QoS 1 in bulk; each reports its CPU share, printed as "busiest load generator", so a reader can check
they were not the bottleneck. Cases: 1 -> 1 64 B QoS 0; fan-out 10; 2,000 wildcard filters with a topic
not seen before in every message; QoS 1 to a persistent subscriber (the persistence cost) and the QoS 1
PUBLISH -> PUBACK round trip at 200 Hz.

Latency: protocol v1 expression messages at 200 Hz (send stamp in the message, receive time minus stamp)
through bare paho (TCP_NODELAY) and ferhal.bus while 30 fps of 320x240 JPEG frame messages flow through
the same broker; a bare TCP socket between the same processes is the floor. wrapyfi 0.5.0 (the `bench`
extra) joins when installed.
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

import ferhal
from ferhal import Expression
from ferhal.broker import codec
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, decode, encode, now_us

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
    """``ferhal``, ``ferhal-interval``, ``ferhal-sync`` (persistence modes), ``mosquitto``, ``mosquitto-persist``."""
    port = free_port()
    tmp = tmp / name
    tmp.mkdir()
    if name.startswith("mosquitto"):
        conf = tmp / "mosquitto.conf"
        persist = f"persistence true\npersistence_location {tmp}/\n" if name.endswith("persist") else ""
        as_root = "user root\n" if os.geteuid() == 0 else ""
        conf.write_text(
            f"{as_root}listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n{persist}"
            f"max_inflight_messages {INFLIGHT}\nmax_queued_messages {QUEUED}\n"
            "set_tcp_nodelay true\n"  # as ferhal-broker always does; mosquitto's default leaves Nagle on
        )
        cmd = [shutil.which("mosquitto") or "/usr/sbin/mosquitto", "-c", str(conf)]
    else:
        script = Path(sys.executable).with_name("ferhal-broker")
        cmd = [str(script)] if script.exists() else [sys.executable, "-m", "ferhal.broker.cli"]
        conf = tmp / "ferhal.toml"
        mode = name.partition("-")[2]
        persist = f'[persistence]\npath = "{tmp}/store"\nmode = "{mode}"\n' if mode else ""
        conf.write_text(f"[limits]\nmax_inflight = {INFLIGHT}\nmax_queued_messages = {QUEUED}\n{persist}")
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


# --- throughput: raw-socket load generators ------------------------------------------------------
# Each publisher and subscriber is its own process speaking MQTT over a bare socket: the publisher sends
# pre-encoded PUBLISH packets in 256 KiB writes, the subscriber counts bytes (every packet of a case has the
# same length) and answers QoS 1 with PUBACKs built in bulk. Each reports its CPU share, so the run shows
# the load generators were not the bottleneck (a generator near 100 % of a core would be).

SUB_BUF = 4 * 1024 * 1024


def _sock(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=30)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SUB_BUF)
    return s


def _read_packet(s: socket.socket, dec: codec.StreamDecoder, pending: list) -> codec.Packet:  # noqa: ANN001
    while not pending:
        data = s.recv(65536)
        if not data:
            raise ConnectionError("closed by the broker")
        pending += dec.feed(data)
    return pending.pop(0)


def _mqtt_connect(port: int, cid: str, clean: bool = True) -> tuple[socket.socket, codec.StreamDecoder, list]:
    s = _sock(port)
    s.sendall(codec.encode(codec.Connect(client_id=cid, clean_session=clean, keep_alive=0)))
    dec, pending = codec.StreamDecoder(), []
    ack = _read_packet(s, dec, pending)
    assert isinstance(ack, codec.Connack) and ack.return_code == 0, ack
    return s, dec, pending


def _cpu_self() -> float:
    t = os.times()
    return t.user + t.system


def raw_subscriber(port: int, filters: list[str], qos: int, expected: int, length: int, cid: str, clean: bool,
                   ready, start, results) -> None:  # noqa: ANN001
    s, dec, pending = _mqtt_connect(port, cid, clean)
    for i in range(0, len(filters), 500):
        s.sendall(codec.encode(codec.Subscribe(1 + i, [(f, qos) for f in filters[i : i + 500]])))
        assert isinstance(_read_packet(s, dec, pending), codec.Suback)
    ready.wait()
    start.wait()
    cpu0, wall0 = _cpu_self(), time.monotonic()
    n = 0
    first = last = 0.0
    rest = b""
    s.settimeout(3.0)  # QoS 0 may be dropped: stop when nothing came for 3 s
    pid_at = None
    while n < expected:
        try:
            data = s.recv(1 << 20)
        except TimeoutError:
            break
        if not data:
            break
        now = time.monotonic()
        if not first:
            first = now
        last = now
        if qos:
            buf = rest + data
            k = len(buf) // length
            if pid_at is None and k:
                hlen = 2 if length - 2 < 128 else 3
                pid_at = hlen + 2 + int.from_bytes(buf[hlen : hlen + 2], "big")
            acks = b"".join(b"\x40\x02" + buf[j * length + pid_at : j * length + pid_at + 2] for j in range(k))
            s.sendall(acks)
            rest = buf[k * length :]
            n += k
        else:
            total = len(rest) + len(data)
            n += total // length
            rest = b"\0" * (total % length)
    cpu = (_cpu_self() - cpu0) / max(time.monotonic() - wall0, 1e-9)
    s.close()
    results.put(("sub", n, first, last, cpu))


def raw_publisher(port: int, topics: list[str], qos: int, count: int, ready, start, results) -> None:  # noqa: ANN001
    s, dec, pending = _mqtt_connect(port, f"pub-{os.getpid()}")
    payload = b"x" * PAYLOAD
    pkts = [codec.encode(codec.Publish(topics[i % len(topics)], payload, qos=qos, packet_id=(i % 65535) + 1 if qos
                                       else None)) for i in range(count if (qos or len(topics) > 1) else 1)]
    blob = b"".join(pkts) if len(pkts) > 1 else pkts[0] * count
    ready.wait()
    start.wait()
    cpu0, t0 = _cpu_self(), time.monotonic()
    view = memoryview(blob)
    s.setblocking(False)
    acked = 0
    sent = 0
    while sent < len(blob) or (qos and acked < count):
        r, w, _ = select.select([s], [s] if sent < len(blob) else [], [], 30)
        if not r and not w:
            break
        if w:
            sent += s.send(view[sent : sent + 262144])
        if r:
            data = s.recv(1 << 20)
            if not data:
                break
            acked += len(data) // 4  # PUBACKs, 4 bytes each
    wall = time.monotonic() - t0
    results.put(("pub", wall, (_cpu_self() - cpu0) / max(wall, 1e-9)))
    s.close()


def packet_length(topic: str, qos: int) -> int:
    return len(codec.encode(codec.Publish(topic, b"x" * PAYLOAD, qos=qos, packet_id=1 if qos else None)))


def throughput(port: int, qos: int, fanout: int, publishers: int, per_pub: int, wildcard: int = 0,
               clean: bool = True) -> tuple[float, float, float]:
    """(delivered messages/s, fraction delivered, the busiest load generator's CPU share of one core).

    Rate = messages delivered to all subscribers / (last arrival - the moment the publishers start).

    ``wildcard`` N: the subscriber holds N filters ``bench/w/NNNN/+`` and every message goes to a topic
    not seen before (``bench/w/NNNN/<serial>``), each matching exactly one filter."""
    ctx = mp.get_context("fork")
    ready = ctx.Barrier(fanout + publishers + 1)
    start = ctx.Barrier(fanout + publishers + 1)
    results = ctx.Queue()
    base = f"bench/{qos}/{fanout}/{time.monotonic_ns()}"
    if wildcard:
        filters = [f"bench/w/{i:04d}/+" for i in range(wildcard)]
        topics_for = [[f"bench/w/{i % wildcard:04d}/{p}{i:07d}" for i in range(per_pub)] for p in range(publishers)]
    else:
        filters = [base]
        topics_for = [[base]] * publishers
    length = packet_length(topics_for[0][0], qos)
    expected = per_pub * publishers
    procs = [ctx.Process(target=raw_subscriber, args=(port, filters, qos, expected, length,
                                                      f"sub-{i}-{time.monotonic_ns()}", clean, ready, start, results))
             for i in range(fanout)]
    procs += [ctx.Process(target=raw_publisher, args=(port, topics_for[p], qos, per_pub, ready, start, results))
              for p in range(publishers)]
    for p in procs:
        p.start()
    ready.wait(120)
    start.wait(120)
    t0 = time.monotonic()  # CLOCK_MONOTONIC is one clock for every process: the publishers start now
    subs, cpus = [], []
    for _ in range(len(procs)):
        r = results.get(timeout=300)
        cpus.append(r[-1])
        if r[0] == "sub":
            subs.append(r)
    for p in procs:
        p.join(30)
    got = sum(r[1] for r in subs)
    last = max((r[3] for r in subs if r[1]), default=t0)
    return got / max(last - t0, 1e-9), got / (expected * fanout), max(cpus)


def ack_latency(port: int, seconds: float, persistent_sub: bool) -> list[float]:
    """QoS 1 PUBLISH -> PUBACK round trip (µs) at 200 Hz, with a (persistent) subscriber taking the messages."""
    topic = f"bench/ack/{time.monotonic_ns()}"
    sub, sdec, spend = _mqtt_connect(port, f"acksub-{time.monotonic_ns()}", clean=not persistent_sub)
    sub.sendall(codec.encode(codec.Subscribe(1, [(topic, 1)])))
    assert isinstance(_read_packet(sub, sdec, spend), codec.Suback)
    pub, pdec, ppend = _mqtt_connect(port, f"ackpub-{time.monotonic_ns()}")
    out: list[float] = []
    end = time.monotonic() + seconds
    i = 0
    while time.monotonic() < end:
        i += 1
        pid = (i % 65535) + 1
        t0 = time.perf_counter_ns()
        pub.sendall(codec.encode(codec.Publish(topic, b"x" * PAYLOAD, qos=1, packet_id=pid)))
        while not isinstance(_read_packet(pub, pdec, ppend), codec.Puback):
            pass
        out.append((time.perf_counter_ns() - t0) / 1000)
        m = _read_packet(sub, sdec, spend)
        if isinstance(m, codec.Publish) and m.packet_id:
            sub.sendall(codec.encode(codec.Puback(m.packet_id)))
        time.sleep(1 / PING_HZ)
    pub.close()
    sub.close()
    return out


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
    ap.add_argument("--messages", type=int, default=200000, help="QoS 0 messages, one publisher to one subscriber")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each latency run")
    ap.add_argument("--rounds", type=int, default=2, help="repeat each case, peers interleaved; report medians")
    ap.add_argument("--no-wrapyfi", action="store_true")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.messages, args.seconds, args.rounds = 40000, 2.0, 1
    t_start = time.monotonic()
    have_wrapyfi = not args.no_wrapyfi and importlib.util.find_spec("wrapyfi") and importlib.util.find_spec("zmq")
    if not args.no_wrapyfi and not have_wrapyfi:
        print("wrapyfi or pyzmq not installed (pip install 'ferhal[bench]'): wrapyfi columns skipped", file=sys.stderr)
    jpeg = make_jpeg()
    n = args.messages
    # (label, qos, fan-out, messages, wildcard filters, persistent subscriber, peers)
    main_peers = ["ferhal", "mosquitto"]
    persist_peers = ["ferhal", "ferhal-interval", "ferhal-sync", "mosquitto", "mosquitto-persist"]
    cases = [
        ("1 -> 1, 64 B QoS 0", 0, 1, n, 0, False, main_peers),
        ("fan-out 10, 64 B QoS 0", 0, 10, n // 10, 0, False, main_peers),
        ("2,000 wildcard filters, distinct topics, QoS 0", 0, 1, n // 2, 2000, False, main_peers),
        ("1 -> 1 QoS 1, persistent subscriber", 1, 1, n // 10, 0, True, persist_peers),
    ]
    lat_cases = [("ferhal", "paho"), ("mosquitto", "paho"), ("ferhal", "bus"), ("mosquitto", "bus"),
                 ("ferhal", "tcp")] + ([("wrapyfi", "wrapyfi")] if have_wrapyfi else [])
    tput: dict[tuple[str, str], list[tuple[float, float, float]]] = {}
    lat: dict[tuple[str, str], list[dict[str, list[float]]]] = {}
    acks: dict[str, list[list[float]]] = {}
    with tempfile.TemporaryDirectory() as td:
        started = {name: start_broker(name, Path(td)) for name in persist_peers}
        wrapyfi = Wrapyfi(Path(td)) if have_wrapyfi else None
        try:
            for rnd in range(args.rounds):
                for label, qos, fanout, count, wild, persistent, peers in cases:
                    for name in peers if rnd % 2 == 0 else peers[::-1]:  # interleaved against drift in load
                        proc, port = started[name]
                        cpu0 = cpu_seconds(proc.pid)
                        rate, frac, gen_cpu = throughput(port, qos, fanout, 1, count, wild, clean=not persistent)
                        us_per_msg = (cpu_seconds(proc.pid) - cpu0) / max(frac * count * fanout, 1) * 1e6
                        tput.setdefault((name, label), []).append((rate, frac, us_per_msg, gen_cpu))
                        print(f"round {rnd} {name:17s} {label}: {rate:9.0f} msg/s delivered ({frac:.1%}), broker CPU "
                              f"{us_per_msg:.1f} us/msg, busiest load generator {gen_cpu:.0%} of a core", flush=True)
                    if wrapyfi is not None and qos == 0 and not wild:
                        rate, frac, us_per_msg = wrapyfi.throughput(fanout, 1, count)
                        tput.setdefault(("wrapyfi", label), []).append((rate, frac, us_per_msg, float("nan")))
                for name in persist_peers if rnd % 2 == 0 else persist_peers[::-1]:
                    r = ack_latency(started[name][1], args.seconds, persistent_sub=True)
                    acks.setdefault(name, []).append(r)
                    print(f"round {rnd} {name:17s} QoS 1 PUBLISH -> PUBACK p50 {pct(r, .5):.0f} us p99 "
                          f"{pct(r, .99):.0f} us (n={len(r)})", flush=True)
                for name, kind in lat_cases if rnd % 2 == 0 else lat_cases[::-1]:
                    if name == "wrapyfi":
                        r = wrapyfi.latency(args.seconds, jpeg)  # type: ignore[union-attr]
                    else:
                        r = latency_mqtt(started[name][1], kind, args.seconds, jpeg)
                    lat.setdefault((name, kind), []).append(r)
                    la = r["latency_us"]
                    print(f"round {rnd} {name:10s} {kind:7s} expression latency beside 30 fps JPEG: p50 "
                          f"{pct(la, .5) / 1e3:.3f} ms  p99 {pct(la, .99) / 1e3:.3f} ms  (n={len(la)})", flush=True)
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

    print(f"\nmedians of {args.rounds} round(s); raw-socket load generators, one process each; payload {PAYLOAD} B")
    print("| case | ferhal-broker | mosquitto | ferhal / mosquitto | broker CPU µs/msg ferhal / mosquitto "
          "| busiest generator (% of a core) |")
    print("|---|---|---|---|---|---|")
    for label, *_rest in cases[:3]:
        f, m = tmed("ferhal", label, 0), tmed("mosquitto", label, 0)
        fc, mc = tmed("ferhal", label, 2), tmed("mosquitto", label, 2)
        g = max(tmed("ferhal", label, 3) or 0, tmed("mosquitto", label, 3) or 0)
        lost = min((r[1] for k, runs in tput.items() if k[1] == label for r in runs), default=1.0)
        note = "" if lost >= 0.999 else f" (min delivered {lost:.1%})"
        print(f"| msg/s delivered, {label}{note} | {fmt(f, ',.0f')} | {fmt(m, ',.0f')} | {ratio(f, m)} "
              f"| {fmt(fc, '.1f')} / {fmt(mc, '.1f')} | {g:.0%} |")
    for kind, label in (("paho", "bare paho"), ("bus", "ferhal.bus")):
        f, m = lmed("ferhal", kind, "latency_us", .5), lmed("mosquitto", kind, "latency_us", .5)
        f99, m99 = lmed("ferhal", kind, "latency_us", .99), lmed("mosquitto", kind, "latency_us", .99)
        print(f"| expression latency p50 (ms) beside 30 fps frames, {label} | {fmt(f and f / 1e3, '.3f')} "
              f"| {fmt(m and m / 1e3, '.3f')} | {ratio(f, m)} | p99 {fmt(f99 and f99 / 1e3, '.3f')} / "
              f"{fmt(m99 and m99 / 1e3, '.3f')} ms | |")
    floor = lmed("ferhal", "tcp", "latency_us", .5)
    floor_ms = fmt(floor and floor / 1e3, ".3f")
    print(f"| bare TCP socket between the same processes, no broker (floor), p50 (ms) | {floor_ms} | | | | |")
    label = cases[3][0]
    print(f"\npersistence: {label} ({cases[3][3]} messages), and QoS 1 PUBLISH -> PUBACK round trip at {PING_HZ} Hz")
    print("| broker | msg/s delivered | vs. the same broker without persistence | PUBACK p50 (µs) | PUBACK p99 (µs) |")
    print("|---|---|---|---|---|")
    for name in persist_peers:
        base = "ferhal" if name.startswith("ferhal") else "mosquitto"
        r = tmed(name, label, 0)
        a50 = statistics.median(pct(x, .5) for x in acks[name]) if acks.get(name) else None
        a99 = statistics.median(pct(x, .99) for x in acks[name]) if acks.get(name) else None
        print(f"| {name} | {fmt(r, ',.0f')} | {ratio(r, tmed(base, label, 0))} | {fmt(a50, '.0f')} "
              f"| {fmt(a99, '.0f')} |")
    print(f"\nwhole run {time.monotonic() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
