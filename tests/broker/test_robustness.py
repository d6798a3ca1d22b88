"""Bad input over raw sockets: after each the broker closes only that connection, goes on serving others,
and loses no QoS 1/2 message of a long-lived subscriber. Spec-mandated closes run on both brokers."""

from __future__ import annotations

import socket
import struct
from collections.abc import Iterator

import pytest
from broker_helpers import DEADLINE, BrokerProc, Paho, Raw, uid, wait_for

from ferhal.broker import codec


@pytest.fixture(scope="module")
def witness(broker: BrokerProc) -> Iterator[tuple[Paho, Paho, str]]:
    """A subscriber and a publisher connected for the whole module, across every bad input."""
    topic = uid("witness")
    sub = Paho(broker.port, client_id=uid("wsub"))
    sub.connect()
    sub.subscribe((topic, 2))
    pub = Paho(broker.port, client_id=uid("wpub"))
    pub.connect()
    yield sub, pub, topic
    sub.disconnect()
    pub.disconnect()


def still_serving(witness: tuple[Paho, Paho, str], tag: str) -> None:
    """Publish QoS 1 and 2 messages over the long-lived connections; every one must arrive, in order."""
    sub, pub, topic = witness
    assert not sub.disconnected and not pub.disconnected
    sent = [(f"{tag}-{i}".encode(), 1 + i % 2) for i in range(6)]
    for payload, q in sent:
        pub.publish(topic, payload, qos=q)
    got = sub.expect(len(sent))
    for q in (1, 2):
        assert [m.payload for m in got if m.qos == q] == [p for p, qq in sent if qq == q]


def _connected(broker: BrokerProc) -> Raw:
    r = Raw(broker.port)
    assert r.connect(uid("bad")).return_code == 0
    return r


BAD_AFTER_CONNECT = {
    "publish-wildcard-topic": b"\x30\x05\x00\x03a/+",
    "publish-hash-topic": b"\x30\x05\x00\x03a/#",
    "publish-invalid-utf8": b"\x30\x04\x00\x02\xc3\x28",
    "publish-nul-in-topic": b"\x30\x05\x00\x03a\x00b",
    "publish-qos3": b"\x36\x05\x00\x01a\x00\x01",
    "subscribe-bad-flags": b"\x80\x06\x00\x01\x00\x01a\x00",
    "subscribe-reserved-qos-bits": b"\x82\x06\x00\x01\x00\x01a\x04",
    "subscribe-no-topics": b"\x82\x02\x00\x01",
    "puback-too-long": b"\x40\x03\x00\x01\x00",
    "pingreq-with-body": b"\xc0\x01\x00",
    "puback-packet-id-0": b"\x40\x02\x00\x00",
    "pubrel-bad-flags": b"\x60\x02\x00\x01",
    "reserved-type-0": b"\x00\x00",
    "reserved-type-15": b"\xf0\x00",
    "remaining-length-5-bytes": b"\x30\xff\xff\xff\xff\x01",
    "topic-length-past-end": b"\x30\x04\x00\x09ab",
    "second-connect": codec.encode(codec.Connect(client_id="again")),
    "connack-from-client": b"\x20\x02\x00\x00",
}


# Packets the spec defines but does not spell a MUST-close for; mosquitto tolerates them, ferhal is strict.
FERHAL_STRICT = {"puback-too-long", "pingreq-with-body"}


@pytest.mark.parametrize("name", BAD_AFTER_CONNECT)
def test_malformed_packet_closes_only_that_connection(broker, witness, name: str) -> None:
    if broker.name != "ferhal" and name in FERHAL_STRICT:
        pytest.skip(f"{broker.name} tolerates {name}; the spec gives no MUST here")
    data = BAD_AFTER_CONNECT[name]
    r = _connected(broker)
    r.send(data)
    assert r.closed_by_broker()
    r.close()
    still_serving(witness, uid())


BAD_CONNECT = {
    "connect-reserved-flag": b"\x10\x0d\x00\x04MQTT\x04\x03\x00\x3c\x00\x01c",
    "connect-password-without-user": b"\x10\x10\x00\x04MQTT\x04\x42\x00\x3c\x00\x01c\x00\x01p",
    "connect-truncated-client-id": b"\x10\x0d\x00\x04MQTT\x04\x02\x00\x3c\x00\x05c",
    "connect-length-too-long": b"\x10\x0e\x00\x04MQTT\x04\x02\x00\x3c\x00\x01cX",
    "connect-bad-flags-in-header": b"\x1f\x0d\x00\x04MQTT\x04\x02\x00\x3c\x00\x01c",
    "connect-invalid-utf8-client-id": b"\x10\x0e\x00\x04MQTT\x04\x02\x00\x3c\x00\x02\xc3\x28",
    "garbage": b"GET / HTTP/1.1\r\nHost: localhost\r\nUser-Agent: test\r\n\r\n",  # 0x47: type 4, len 32
}


@pytest.mark.parametrize("data", BAD_CONNECT.values(), ids=BAD_CONNECT.keys())
def test_malformed_connect_closes(broker, witness, data: bytes) -> None:
    r = Raw(broker.port)
    r.send(data)
    assert r.closed_by_broker()
    r.close()
    still_serving(witness, uid())


def test_truncated_packet_then_hangup(broker, witness) -> None:
    """A client that sends half a PUBLISH and drops the line: the half is discarded, its will published."""
    sub, pub, topic = witness
    r = Raw(broker.port)
    r.connect(uid("half"), will_topic=topic, will_payload=b"half-will", will_qos=2)
    full = codec.encode(codec.Publish(topic, b"never complete", qos=1, packet_id=9))
    r.send(full[: len(full) // 2])
    r.sock.shutdown(socket.SHUT_RDWR)
    r.close()
    m = sub.expect(1)[0]
    assert (m.payload, m.qos) == (b"half-will", 2)
    still_serving(witness, uid())


def test_many_clients_at_once(broker, witness) -> None:
    """200 clients connect, subscribe and each get a QoS 1 message."""
    topic = uid("crowd")
    clients = []
    try:
        for i in range(200):
            r = Raw(broker.port)
            r.send_packet(codec.Connect(client_id=f"{topic}-{i}", keep_alive=60))
            clients.append(r)
        for r in clients:
            assert r.read() == codec.Connack(0, False)
            r.send_packet(codec.Subscribe(1, [(topic, 1)]))
        for r in clients:
            assert r.read() == codec.Suback(1, [1])
        sub, pub, _ = witness
        pub.publish(topic, b"to all", qos=1)
        for r in clients:
            p = r.read()
            assert isinstance(p, codec.Publish) and p.payload == b"to all" and p.qos == 1
            r.send_packet(codec.Puback(p.packet_id))
    finally:
        for r in clients:
            r.close()
    still_serving(witness, uid())


# --- ferhal-only limits (settings mosquitto configures differently) ---------------------------------


def test_oversized_packet_refused_from_its_header(ferhal_factory, paho_factory) -> None:
    b = ferhal_factory("[limits]\nmax_packet_size = 1024\n")
    r = Raw(b.port)
    r.connect(uid("big"))
    r.send(b"\x30" + codec.encode_remaining_length(100 * 1024 * 1024))  # claims 100 MiB, sends none of it
    assert r.closed_by_broker()
    ok = paho_factory(b.port)
    ok.connect()
    t = uid("small")
    ok.subscribe((t, 1))
    ok.publish(t, b"x" * 900, qos=1)
    assert ok.expect(1)[0].payload == b"x" * 900
    r2 = Raw(b.port)
    r2.connect(uid("big2"))
    r2.send(codec.encode(codec.Publish(t, b"y" * 2000, qos=1, packet_id=1)))
    assert r2.closed_by_broker()
    ok.publish(t, b"after", qos=1)
    assert ok.expect(1)[0].payload == b"after"  # the over-limit message was not routed


def test_silent_client_is_closed_after_connect_timeout(ferhal_factory, paho_factory) -> None:
    b = ferhal_factory("[limits]\nconnect_timeout = 0.5\n")
    silent = Raw(b.port)
    slow = Raw(b.port)
    slow.send(codec.encode(codec.Connect(client_id="slowloris"))[:5])  # part of a CONNECT, then nothing
    assert silent.closed_by_broker()
    assert slow.closed_by_broker()
    c = paho_factory(b.port)
    c.connect()


def test_connection_limit_answers_server_unavailable(ferhal_factory) -> None:
    b = ferhal_factory("[limits]\nmax_connections = 3\n")
    keep: list[Raw] = []

    def one_more() -> bool:
        # The start-up probe's connection may still count for a moment: retry until a slot is ours.
        r = Raw(b.port)
        if r.connect(f"k{len(keep)}").return_code == 0:
            keep.append(r)
            return True
        r.close()
        return False

    for _ in range(3):
        wait_for(one_more, what="a connection slot")
    extra = Raw(b.port)
    extra.send_packet(codec.Connect(client_id="extra"))
    assert extra.read() == codec.Connack(codec.ConnackCode.SERVER_UNAVAILABLE, False)
    assert extra.closed_by_broker()
    keep.pop().close()

    def admitted() -> bool:
        r = Raw(b.port)
        try:
            return r.connect("late").return_code == 0
        finally:
            r.close()

    wait_for(admitted, what="a free connection slot")


def test_will_published_on_takeover(ferhal_factory, paho_factory) -> None:
    b = ferhal_factory()
    t = uid("tw")
    watcher = paho_factory(b.port)
    watcher.connect()
    watcher.subscribe((t, 1))
    cid = uid("same")
    old = Raw(b.port)
    old.connect(cid, will_topic=t, will_payload=b"taken over", will_qos=1)
    new = Raw(b.port)
    assert new.connect(cid).return_code == 0
    assert old.closed_by_broker()
    assert watcher.expect(1)[0].payload == b"taken over"


def _rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError("no VmRSS")


def test_slow_subscriber_drops_oldest_qos0_and_does_not_slow_others(ferhal_factory, paho_factory) -> None:
    b = ferhal_factory("[limits]\nmax_queued_messages = 50\n[sys]\ninterval = 0.2\n")
    t = uid("flood")
    slow = Raw(b.port)
    slow.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    slow.connect(uid("slow"))
    slow.send_packet(codec.Subscribe(1, [(t, 0)]))
    assert isinstance(slow.read(), codec.Suback)  # ...and then it never reads again
    fast = paho_factory(b.port)
    fast.connect()
    fast.subscribe((t, 0))
    stats = paho_factory(b.port)
    stats.connect()
    stats.subscribe(("$SYS/broker/messages/dropped", 0))
    pub = paho_factory(b.port)
    pub.connect()
    rss_before = _rss_kib(b.proc.pid)
    n = 800
    payload = b"z" * 65536
    for start in range(0, n, 20):  # paced by the fast subscriber: it must keep getting every message
        for i in range(start, start + 20):
            pub.client.publish(t, struct.pack("!I", i) + payload, qos=0)
        got = fast.expect(20)
        assert [struct.unpack("!I", m.payload[:4])[0] for m in got] == list(range(start, start + 20))
    grown_mib = (_rss_kib(b.proc.pid) - rss_before) / 1024
    assert grown_mib < 25, f"broker grew {grown_mib:.0f} MiB while a subscriber stalled on 50 MiB of messages"

    def dropped() -> int:
        while True:
            m = stats.expect(1, timeout=DEADLINE)[0]
            if int(m.payload) > 0:
                return int(m.payload)

    assert dropped() > 0
    slow.close()


def test_offline_queue_is_bounded_and_keeps_the_oldest(ferhal_factory, paho_factory) -> None:
    b = ferhal_factory("[limits]\nmax_queued_messages = 5\n[sys]\ninterval = 0.2\n")
    t = uid("offq")
    cid = uid("off")
    c = paho_factory(b.port, client_id=cid, clean=False)
    c.connect()
    c.subscribe((t, 1))
    c.disconnect()
    pub = paho_factory(b.port)
    pub.connect()
    for i in range(12):
        pub.publish(t, f"m{i}".encode(), qos=1)
    back = paho_factory(b.port, client_id=cid, clean=False)
    assert back.connect() == (0, True)
    assert [m.payload for m in back.expect(5)] == [f"m{i}".encode() for i in range(5)]
    pub.publish(t, b"live", qos=1)
    assert back.expect(1)[0].payload == b"live"  # nothing else was queued before it
    stats = paho_factory(b.port)
    stats.connect()
    stats.subscribe(("$SYS/broker/messages/dropped", 0))
    while (dropped := int(stats.expect(1)[0].payload)) < 7:
        pass
    assert dropped == 7  # the 7 newest of 12, no more


def test_client_that_never_reads_is_not_read_either(ferhal_factory, paho_factory) -> None:
    """Backpressure: a client flooding PUBREL (each answered by PUBCOMP) without reading gets stalled
    by TCP once its answers back up, instead of growing the broker's memory."""
    b = ferhal_factory()
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    s.connect(("127.0.0.1", b.port))
    try:
        s.sendall(codec.encode(codec.Connect(client_id=uid("flood"))))
        chunk = codec.encode(codec.Pubrel(1)) * 16384
        limit, sent = 48 * 2**20, 0
        s.settimeout(3)
        try:
            while sent < limit:
                s.sendall(chunk)
                sent += len(chunk)
        except TimeoutError:
            pass
        assert sent < limit // 2, f"the broker read {sent / 2**20:.0f} MiB from a client that reads nothing"
        ok = paho_factory(b.port)
        ok.connect()
        t = uid("bp")
        ok.subscribe((t, 1))
        ok.publish(t, b"still here", qos=1)
        assert ok.expect(1)[0].payload == b"still here"
    finally:
        s.close()
