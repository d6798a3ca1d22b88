"""The bus client against a hostile broker (issue 18 item 5): a raw-socket fake broker on 127.0.0.1 sends
oversized packets, publishes above the granted QoS, huge and invalid topics; the client stays bounded."""

from __future__ import annotations

import json
import logging
import socket
import subprocess
import sys
import threading
import time

import pytest

import ferhal
from ferhal.protocol import Expression, ExpressionMessage, State, StatusMessage, encode

DEADLINE = 10.0
MIB = 1 << 20


def _remaining(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n % 128, n // 128
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def publish_packet(topic: bytes, payload: bytes, qos: int = 0, mid: int = 1) -> bytes:
    """An MQTT 3.1.1 PUBLISH (spec §3.3), built by hand so any topic bytes and sizes can be sent."""
    var = len(topic).to_bytes(2, "big") + topic + (mid.to_bytes(2, "big") if qos else b"")
    return bytes((0x30 | (qos << 1),)) + _remaining(len(var) + len(payload)) + var + payload


class FakeBroker:
    """Accepts one client at a time: CONNACK, SUBACK granting QoS 0, PINGRESP; the test pushes packets."""

    def __init__(self, granted: int = 0) -> None:
        self.granted = granted
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.conn: socket.socket | None = None
        self.subscribed = threading.Event()
        self.received: list[int] = []  # packet types the client sent
        self.published: list[str] = []  # topics the client published on
        self._stop = False
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def _read(self, conn: socket.socket, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = conn.recv(n - len(data))
            if not chunk:
                raise ConnectionError("client closed")
            data += chunk
        return data

    def _serve(self) -> None:
        self.server.settimeout(0.2)
        while not self._stop:
            try:
                conn, _ = self.server.accept()
            except (TimeoutError, OSError):
                continue
            self.conn = conn
            try:
                while not self._stop:
                    head = self._read(conn, 1)[0]
                    n, mult = 0, 1
                    while True:
                        b = self._read(conn, 1)[0]
                        n += (b & 0x7F) * mult
                        mult *= 128
                        if not b & 0x80:
                            break
                    body = self._read(conn, n)
                    kind = head >> 4
                    self.received.append(kind)
                    if kind == 1:  # CONNECT
                        conn.sendall(b"\x20\x02\x00\x00")
                    elif kind == 8:  # SUBSCRIBE: grant every filter at self.granted
                        filters = 0
                        pos = 2
                        names = []
                        while pos < len(body):
                            size = int.from_bytes(body[pos : pos + 2], "big")
                            names.append(body[pos + 2 : pos + 2 + size])
                            pos += 2 + size + 1
                            filters += 1
                        conn.sendall(bytes((0x90, 2 + filters)) + body[:2] + bytes((self.granted,)) * filters)
                        # ready once it follows its input (a node first reads back its own status topic)
                        if any(not n.startswith(b"ferhal/status/") for n in names):
                            self.subscribed.set()
                    elif kind == 3:  # PUBLISH from the client
                        self.published.append(body[2 : 2 + int.from_bytes(body[:2], "big")].decode("utf-8", "replace"))
                    elif kind == 12:  # PINGREQ
                        conn.sendall(b"\xd0\x00")
                    elif kind == 14:  # DISCONNECT
                        break
            except (ConnectionError, OSError):
                pass
            finally:
                conn.close()

    def send(self, data: bytes) -> None:
        assert self.conn is not None
        self.conn.sendall(data)

    def close(self) -> None:
        self._stop = True
        self.server.close()
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError:
                pass
        self._thread.join(timeout=5)


@pytest.fixture
def fake():
    brokers: list[FakeBroker] = []

    def make(granted: int = 0) -> FakeBroker:
        b = FakeBroker(granted)
        brokers.append(b)
        return b

    yield make
    for b in brokers:
        b.close()


def _expression(seq: int = 1) -> bytes:
    return encode(ExpressionMessage(category=Expression.HAPPY, confidence=0.5, source="x", seq=seq))


def _subscribed(fake_broker: FakeBroker, closing, pattern: str = "ferhal/#", qos: int = 0, **kw):
    bus = closing(ferhal.connect(fake_broker.url, **kw))
    got: list = []
    bus.subscribe(pattern, lambda t, m: got.append((t, m)), qos=qos)
    assert fake_broker.subscribed.wait(DEADLINE)
    return bus, got


def _wait(cond, what: str) -> None:
    end = time.monotonic() + DEADLINE
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.02)


# --------------------------------------------------------------------------- size


def test_an_oversized_packet_is_read_and_dropped_and_the_connection_stays_up(fake, closing):
    broker = fake()
    bus, got = _subscribed(broker, closing, max_pixels=1000)  # frames of at most 3 * 1000 + 4096 bytes
    broker.send(publish_packet(b"ferhal/frames/cam", b"\0" * (2 * MIB)))
    broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(7)))
    _wait(lambda: got, "the message after the oversized one")
    assert [m.seq for _, m in got] == [7]
    assert bus.stats.oversized == 1 and bus.stats.disconnects == 0


def test_per_topic_size_limits(fake, closing):
    broker = fake()
    bus, got = _subscribed(broker, closing, pattern="#")
    padded = _expression(1)
    # an expression padded with an unknown key to 5000 bytes: over 4 KiB on the expressions topic
    big = bytes((padded[0] + 1,)) + padded[1:] + b"\x18\x63\x59" + (5000).to_bytes(2, "big") + b"\0" * 5000
    broker.send(publish_packet(b"ferhal/expressions/esr9", big))
    broker.send(publish_packet(b"lab/elsewhere/expr", big))  # any topic: an expression over 4 KiB is refused
    status = encode(StatusMessage(state=State.ONLINE, source="n", seq=1))
    broker.send(publish_packet(b"ferhal/status/n", status))
    _wait(lambda: got, "the status")
    assert [t for t, _ in got] == ["ferhal/status/n"]
    assert bus.stats.oversized == 1 and bus.stats.undecodable == 1


_PEAK = r"""
import json, sys, time
import ferhal
def status(key):
    with open("/proc/self/status") as f:
        return int(next(ln for ln in f if ln.startswith(key + ":")).split()[1])
bus = ferhal.connect(sys.argv[1])
stream = bus.messages("ferhal/#", timeout=20)
rss = status("VmRSS")
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
print("ready", flush=True)
for topic, msg in stream:
    break
print(json.dumps({"growth_kib": status("VmHWM") - rss, "topic": topic, "stats": bus.stats.as_dict()}))
bus.close()
"""


@pytest.mark.slow
def test_a_250_mib_publish_costs_the_client_no_more_than_its_stated_bound(fake):
    broker = fake()
    proc = subprocess.Popen([sys.executable, "-c", _PEAK, broker.url], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        assert broker.subscribed.wait(DEADLINE)
        chunk = b"\0" * MIB
        broker.send(publish_packet(b"ferhal/frames/cam", b"")[:1] + _remaining(250 * MIB + 19)
                    + (17).to_bytes(2, "big") + b"ferhal/frames/cam")
        for _ in range(250):
            broker.send(chunk)
        broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(3)))
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    result = json.loads(out.strip().splitlines()[-1])
    assert result["topic"] == "ferhal/expressions/esr9", (result, err[-2000:])
    assert result["stats"]["oversized"] == 1
    # README "Memory bounds": an oversized packet is never held; one read is 1 MiB
    assert result["growth_kib"] < 16 * 1024, result


# --------------------------------------------------------------------------- QoS


def test_publishes_above_the_granted_qos_are_dropped_not_parked(fake, closing):
    broker = fake(granted=0)
    bus, got = _subscribed(broker, closing, qos=0)
    for mid in range(1, 301):  # QoS 2 with no PUBREL ever: paho would park each one
        broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(mid) + b"", qos=2, mid=mid))
    broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(9), qos=1, mid=999))
    broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(1000)))
    _wait(lambda: got, "the QoS 0 message")
    assert [m.seq for _, m in got] == [1000]
    assert bus.stats.qos_dropped == 301
    assert len(bus._client._in_messages) == 0
    assert 4 not in broker.received and 5 not in broker.received  # no PUBACK, no PUBREC went out


def test_a_publish_at_the_qos_asked_for_is_delivered(fake, closing):
    broker = fake(granted=1)
    bus, got = _subscribed(broker, closing, qos=1)
    broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(5), qos=1, mid=5))
    _wait(lambda: got, "the QoS 1 message")
    assert [m.seq for _, m in got] == [5] and bus.stats.qos_dropped == 0
    _wait(lambda: 4 in broker.received, "the PUBACK")


# --------------------------------------------------------------------------- topics


def test_an_invalid_utf8_topic_is_counted_undecodable_and_logged_a_few_times(fake, closing, caplog):
    broker = fake()
    bus, got = _subscribed(broker, closing, pattern="#")
    caplog.set_level(logging.WARNING, logger="ferhal.bus")
    for _ in range(2000):
        broker.send(publish_packet(b"ferhal/\xff\xfe", _expression()))
    broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(4)))
    _wait(lambda: got, "the good message")
    _wait(lambda: bus.stats.undecodable == 2000, "2000 undecodable")
    lines = [r for r in caplog.records if r.name.startswith("ferhal.bus")]
    assert 1 <= len(lines) <= 20
    assert not any(r.exc_info for r in lines)
    assert "UTF-8" in lines[0].getMessage()


def test_the_topic_cache_is_bounded_in_bytes(fake, closing):
    broker = fake()
    bus, got = _subscribed(broker, closing, pattern="#")
    for i in range(100):  # 100 topics of 60 KB: 6 MB of topics if all were cached
        broker.send(publish_packet(b"ferhal/" + str(i).encode() + b"/" + b"t" * 60_000, _expression(i)))
    _wait(lambda: len(got) == 100, "100 messages")
    assert sum(len(t) for t in bus._match_cache) <= 1 << 20
    for i in range(5000):  # and many short topics: at most 4096 of them
        broker.send(publish_packet(b"ferhal/x/" + str(i).encode(), _expression(i)))
    _wait(lambda: len(got) == 5100, "5100 messages")
    assert len(bus._match_cache) <= 4096


def test_a_client_of_expression_topics_only_refuses_big_packets_at_the_socket(fake, closing, caplog):
    broker = fake()
    caplog.set_level(logging.WARNING, logger="ferhal.bus")
    bus, got = _subscribed(broker, closing, pattern="ferhal/expressions/esr9")
    broker.send(publish_packet(b"ferhal/expressions/esr9", b"\0" * 100_000))  # a frame's size is allowed...
    broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(8)))
    _wait(lambda: got, "the expression")
    assert bus.stats.oversized == 1
    # ...but not on a connection that subscribes to expressions only: never read into memory
    assert any("refused an incoming packet of 100025 bytes" in r.getMessage() for r in caplog.records)


# --------------------------------------------------------------------------- daemons under attack

#: README "Memory bounds": peak RSS of each daemon under default settings, whatever the broker sends
BOUNDS_MIB = {"ferhal-drive": 96, "ferhal-link": 64}


def _peak_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return int(next(ln for ln in f if ln.startswith("VmHWM:")).split()[1])


def _attack(broker: FakeBroker, topic: bytes) -> None:
    """Everything issue 18 item 5 measured, sent to one subscriber."""
    broker.send(publish_packet(topic, b"")[:1] + _remaining(250 * MIB + 2 + len(topic)) + len(topic).to_bytes(2, "big")
                + topic)
    chunk = b"\0" * MIB
    for _ in range(250):
        broker.send(chunk)
    for mid in range(1, 3001):  # QoS 2, never a PUBREL
        broker.send(publish_packet(topic, _expression(mid), qos=2, mid=mid))
    for _ in range(2000):
        broker.send(publish_packet(b"ferhal/\xff\xfe", _expression()))
    for i in range(100):
        broker.send(publish_packet(topic + b"/" + str(i).encode() + b"t" * 60_000, _expression(i)))


def _run_daemon(name: str, args: list[str], tmp_path) -> subprocess.Popen:
    log = open(tmp_path / f"{name}.log", "wb")
    module = {"ferhal-drive": "ferhal.drive", "ferhal-link": "ferhal.link"}[name]
    proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=log, stderr=subprocess.STDOUT)
    log.close()
    return proc


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


@pytest.mark.slow
def test_ferhal_drive_stays_inside_its_memory_bound_against_a_hostile_broker(fake, tmp_path):
    from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock

    broker = fake()
    with NaoqiLedsMock(port=0) as mock:
        mock.start()
        proc = _run_daemon("ferhal-drive", ["pepper", "--broker", broker.url, "--url", mock.url, "--fade", "0"],
                           tmp_path)
        try:
            assert broker.subscribed.wait(20), (tmp_path / "ferhal-drive.log").read_text()
            _attack(broker, b"ferhal/expressions/pepper")
            before = mock.call_count
            broker.send(publish_packet(b"ferhal/expressions/pepper", encode(ExpressionMessage(
                category=Expression.ANGER, source="x", seq=1))))
            _wait(lambda: mock.call_count > before, "the expression after the attack reaching the robot")
            peak = _peak_kib(proc.pid)
            assert proc.poll() is None
        finally:
            _stop(proc)
    assert peak / 1024 < BOUNDS_MIB["ferhal-drive"], f"{peak} KiB"


@pytest.mark.slow
def test_ferhal_link_stays_inside_its_memory_bound_against_a_hostile_broker(fake, tmp_path):
    broker = fake()
    proc = _run_daemon("ferhal-link", ["--serial", "loop://", "--name", "led1", "--broker", broker.url], tmp_path)
    try:
        assert broker.subscribed.wait(20), (tmp_path / "ferhal-link.log").read_text()
        _attack(broker, b"ferhal/expressions/led1")
        broker.send(publish_packet(b"ferhal/expressions/led1", _expression(77)))
        # loop:// sends every frame back: the link publishes what "the device" said
        _wait(lambda: "ferhal/devices/led1" in broker.published, "the expression after the attack echoed back")
        peak = _peak_kib(proc.pid)
        assert proc.poll() is None
    finally:
        _stop(proc)
    assert peak / 1024 < BOUNDS_MIB["ferhal-link"], f"{peak} KiB"


def test_a_publish_above_what_the_broker_granted_is_dropped(fake, closing):
    broker = fake(granted=0)  # ferhal asks for QoS 1, the broker grants 0, then sends QoS 1 anyway
    bus, got = _subscribed(broker, closing, qos=1)
    _wait(lambda: bus._granted, "the SUBACK")
    broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(5), qos=1, mid=5))
    broker.send(publish_packet(b"ferhal/expressions/esr9", _expression(6)))
    _wait(lambda: got, "the QoS 0 message")
    assert [m.seq for _, m in got] == [6] and bus.stats.qos_dropped == 1
