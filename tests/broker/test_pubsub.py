"""Core MQTT 3.1.1 behaviour with foreign clients (paho, mosquitto_pub/sub), on both ferhal and mosquitto."""

from __future__ import annotations

import shutil
import subprocess

import pytest
from broker_helpers import DEADLINE, uid

from ferhal.broker import codec


def test_qos_granted_and_delivered_at_the_minimum(broker, paho_factory) -> None:
    t = uid("q")
    sub2 = paho_factory(broker.port)
    sub2.connect()
    sub1 = paho_factory(broker.port)
    sub1.connect()
    assert sub2.subscribe((f"{t}/#", 2)) == [2]
    assert sub1.subscribe((f"{t}/#", 1)) == [1]
    pub = paho_factory(broker.port)
    pub.connect()
    for q in (0, 1, 2):
        pub.publish(f"{t}/x", f"m{q}".encode(), qos=q)
    got2 = sub2.expect(3)
    got1 = sub1.expect(3)
    assert [(m.payload, m.qos) for m in got2] == [(b"m0", 0), (b"m1", 1), (b"m2", 2)]
    assert [(m.payload, m.qos) for m in got1] == [(b"m0", 0), (b"m1", 1), (b"m2", 1)]
    assert not any(m.retain for m in got1 + got2)


def test_wildcards(broker, paho_factory) -> None:
    t = uid("w")
    plus = paho_factory(broker.port)
    plus.connect()
    plus.subscribe((f"{t}/+/c", 1))
    hash_ = paho_factory(broker.port)
    hash_.connect()
    hash_.subscribe((f"{t}/a/#", 1))
    pub = paho_factory(broker.port)
    pub.connect()
    for topic in (f"{t}/a/c", f"{t}/b/c", f"{t}/a", f"{t}/a/b/c", f"{t}/b/d", f"{t}/end/c"):
        pub.publish(topic, b"x", qos=1)
    pub.publish(f"{t}/a/end", b"x", qos=1)
    assert [m.topic for m in plus.until_marker(f"{t}/end/c")] == [f"{t}/a/c", f"{t}/b/c"]
    assert [m.topic for m in hash_.until_marker(f"{t}/a/end")] == [f"{t}/a/c", f"{t}/a", f"{t}/a/b/c"]


def test_dollar_topics_not_matched_by_leading_wildcards(broker, paho_factory) -> None:
    """'#' must not deliver $SYS topics; '$SYS/#' must (both brokers keep retained $SYS values)."""
    marker = uid("mark")
    everything = paho_factory(broker.port)
    everything.connect()
    everything.subscribe(("#", 0))
    sys_ = paho_factory(broker.port)
    sys_.connect()
    sys_.subscribe(("$SYS/#", 0))
    assert sys_.expect(1)[0].topic.startswith("$SYS/")
    pub = paho_factory(broker.port)
    pub.connect()
    pub.publish(marker, b"m", qos=1)
    before = everything.until_marker(marker)
    assert not [m.topic for m in before if m.topic.startswith("$")]


def test_overlapping_subscriptions_deliver_at_max_qos(broker, paho_factory) -> None:
    t = uid("ov")
    sub = paho_factory(broker.port)
    sub.connect()
    sub.subscribe((f"{t}/#", 0), (f"{t}/+", 2))
    pub = paho_factory(broker.port)
    pub.connect()
    pub.publish(f"{t}/x", b"once", qos=2)
    pub.publish(f"{t}/end", b"end", qos=2)  # matches both filters too, so it comes at QoS 2 after "once"
    got = sub.until_marker(f"{t}/end")
    # The spec allows one copy per matching subscription or one at the maximum QoS; either way a copy
    # at QoS 2 must be there.
    assert {m.payload for m in got} <= {b"once", b"end"}
    assert [m.payload for m in got if m.qos == 2] == [b"once"]
    if broker.name == "ferhal":
        assert [(m.payload, m.qos) for m in got] == [(b"once", 2)]  # ferhal delivers once, at max QoS


def test_retained_set_replace_clear(broker, paho_factory) -> None:
    t = uid("r")
    pub = paho_factory(broker.port)
    pub.connect()
    live = paho_factory(broker.port)
    live.connect()
    live.subscribe((t, 1))
    pub.publish(t, b"one", qos=1, retain=True)
    pub.publish(t, b"two", qos=1, retain=True)
    # existing subscribers get retained publishes as normal messages (retain flag 0)
    assert [(m.payload, m.retain) for m in live.expect(2)] == [(b"one", False), (b"two", False)]
    late = paho_factory(broker.port)
    late.connect()
    late.subscribe((t, 1))
    m = late.expect(1)[0]
    assert (m.payload, m.retain, m.qos) == (b"two", True, 1)
    pub.publish(t, b"", qos=1, retain=True)  # clears
    assert live.expect(1)[0].payload == b""
    later = paho_factory(broker.port)
    later.connect()
    later.subscribe((t, 1), (t + "/m", 1))
    pub.publish(t + "/m", b"marker", qos=1)
    assert later.until_marker(t + "/m") == []


def test_retained_qos_is_min_of_stored_and_granted(broker, paho_factory) -> None:
    t = uid("rq")
    pub = paho_factory(broker.port)
    pub.connect()
    pub.publish(t, b"r2", qos=2, retain=True)
    sub = paho_factory(broker.port)
    sub.connect()
    sub.subscribe((t, 1))
    m = sub.expect(1)[0]
    assert (m.payload, m.qos, m.retain) == (b"r2", 1, True)
    pub.publish(t, b"", qos=0, retain=True)


def test_will_on_abnormal_disconnect(broker, paho_factory) -> None:
    t = uid("will")
    watcher = paho_factory(broker.port)
    watcher.connect()
    watcher.subscribe((t, 1))
    victim = paho_factory(broker.port, client_id=uid("v"), will=(t, b"gone", 1, False))
    victim.connect()
    victim.kill()
    m = watcher.expect(1)[0]
    assert (m.topic, m.payload, m.qos) == (t, b"gone", 1)


def test_retained_will_on_keepalive_expiry(broker, raw_factory, paho_factory) -> None:
    """A client that goes silent past 1.5 x keep-alive is cut off and its (retained) will published."""
    t = uid("ka")
    watcher = paho_factory(broker.port)
    watcher.connect()
    watcher.subscribe((t, 1))
    r = raw_factory(broker.port)
    assert (
        r.connect(
            uid("ka"), keep_alive=1, will_topic=t, will_payload=b"expired", will_qos=1, will_retain=True
        ).return_code
        == 0
    )
    assert r.closed_by_broker(timeout=DEADLINE)
    assert watcher.expect(1)[0].payload == b"expired"
    late = paho_factory(broker.port)
    late.connect()
    late.subscribe((t, 1))
    m = late.expect(1)[0]
    assert (m.payload, m.retain) == (b"expired", True)
    watcher.publish(t, b"", qos=1, retain=True)


def test_no_will_after_disconnect(broker, raw_factory, paho_factory) -> None:
    t = uid("nowill")
    watcher = paho_factory(broker.port)
    watcher.connect()
    watcher.subscribe((t, 1))
    r = raw_factory(broker.port)
    r.connect(uid("c"), will_topic=t, will_payload=b"must not appear", will_qos=1)
    r.send_packet(codec.Disconnect())
    assert r.closed_by_broker()  # the broker has processed DISCONNECT
    watcher.publish(t, b"marker", qos=1)
    assert watcher.expect(1)[0].payload == b"marker"


def test_qos2_exactly_once_and_in_order(broker, paho_factory) -> None:
    t = uid("q2")
    sub = paho_factory(broker.port)
    sub.connect()
    sub.subscribe((t, 2))
    pub = paho_factory(broker.port)
    pub.connect()
    n = 200
    for i in range(n):
        pub.client.publish(t, str(i).encode(), qos=2)
    pub.publish(t, b"end", qos=2)
    got = sub.until_marker(t, b"end")
    assert [m.payload for m in got] == [str(i).encode() for i in range(n)]


def test_qos1_order_preserved(broker, paho_factory) -> None:
    t = uid("ord")
    sub = paho_factory(broker.port)
    sub.connect()
    sub.subscribe((t, 1))
    pub = paho_factory(broker.port)
    pub.connect()
    infos = [pub.client.publish(t, str(i).encode(), qos=1) for i in range(300)]
    for info in infos:
        info.wait_for_publish(DEADLINE)
    assert [m.payload for m in sub.expect(300)] == [str(i).encode() for i in range(300)]


def test_persistent_session_keeps_subscriptions_and_queued_messages(broker, paho_factory) -> None:
    t = uid("ps")
    cid = uid("persist")
    c = paho_factory(broker.port, client_id=cid, clean=False)
    assert c.connect() == (0, False)
    c.subscribe((t, 2))
    c.disconnect()
    pub = paho_factory(broker.port)
    pub.connect()
    for i in range(5):
        pub.publish(t, f"q{i}".encode(), qos=1 + i % 2)
    again = paho_factory(broker.port, client_id=cid, clean=False)
    assert again.connect() == (0, True)  # session present
    got = again.expect(5)
    # Order is guaranteed per QoS level (spec 4.6); paho hands QoS 2 messages over only after PUBREL.
    for q in (1, 2):
        assert [m.payload for m in got if m.qos == q] == [
            f"q{i}".encode() for i in range(5) if 1 + i % 2 == q
        ]
    pub.publish(t, b"live", qos=1)  # the subscription survived too
    assert again.expect(1)[0].payload == b"live"
    again.disconnect()
    clean = paho_factory(broker.port, client_id=cid, clean=True)
    assert clean.connect() == (0, False)
    clean.disconnect()
    back = paho_factory(broker.port, client_id=cid, clean=False)
    assert back.connect() == (0, False)  # the clean session discarded the stored one
    back.disconnect()


def test_unacknowledged_qos1_redelivered_with_dup(broker, raw_factory, paho_factory) -> None:
    t = uid("dup")
    cid = uid("raw")
    r = raw_factory(broker.port)
    assert r.connect(cid, clean=False).return_code == 0
    r.send_packet(codec.Subscribe(1, [(t, 1)]))
    assert isinstance(r.read(), codec.Suback)
    pub = paho_factory(broker.port)
    pub.connect()
    pub.publish(t, b"ack me", qos=1)
    first = r.read()
    assert isinstance(first, codec.Publish) and first.qos == 1 and not first.dup
    r.close()  # no PUBACK
    r2 = raw_factory(broker.port)
    ack = r2.connect(cid, clean=False)
    assert ack.session_present
    again = r2.read()
    assert isinstance(again, codec.Publish)
    assert (again.payload, again.packet_id, again.dup) == (b"ack me", first.packet_id, True)
    r2.send_packet(codec.Puback(again.packet_id))
    r2.send_packet(codec.Disconnect())
    r3 = raw_factory(broker.port)
    assert r3.connect(cid, clean=True).return_code == 0


def test_qos2_pubrel_resent_after_reconnect(broker, raw_factory, paho_factory) -> None:
    t = uid("rel")
    cid = uid("raw2")
    r = raw_factory(broker.port)
    r.connect(cid, clean=False)
    r.send_packet(codec.Subscribe(1, [(t, 2)]))
    assert isinstance(r.read(), codec.Suback)
    pub = paho_factory(broker.port)
    pub.connect()
    pub.publish(t, b"two", qos=2)
    p = r.read()
    assert isinstance(p, codec.Publish) and p.qos == 2
    r.send_packet(codec.Pubrec(p.packet_id))
    rel = r.read()
    assert rel == codec.Pubrel(p.packet_id)
    r.close()  # no PUBCOMP
    r2 = raw_factory(broker.port)
    assert r2.connect(cid, clean=False).session_present
    assert r2.read() == codec.Pubrel(p.packet_id)  # the message itself is not sent again
    r2.send_packet(codec.Pubcomp(p.packet_id))
    r2.send_packet(codec.Pingreq())
    assert isinstance(r2.read(), codec.Pingresp)
    r2.send_packet(codec.Disconnect())
    raw_factory(broker.port).connect(cid, clean=True)


def test_inbound_qos2_duplicate_not_delivered_twice(broker, raw_factory, paho_factory) -> None:
    t = uid("in2")
    sub = paho_factory(broker.port)
    sub.connect()
    sub.subscribe((t, 2))
    r = raw_factory(broker.port)
    r.connect(uid("p"))
    r.send_packet(codec.Publish(t, b"once", qos=2, packet_id=5))
    assert r.read() == codec.Pubrec(5)
    r.send_packet(codec.Publish(t, b"once", qos=2, packet_id=5, dup=True))
    assert r.read() == codec.Pubrec(5)
    r.send_packet(codec.Pubrel(5))
    assert r.read() == codec.Pubcomp(5)
    r.send_packet(codec.Publish(t, b"end", qos=2, packet_id=6))
    assert r.read() == codec.Pubrec(6)
    r.send_packet(codec.Pubrel(6))
    assert r.read() == codec.Pubcomp(6)
    got = [sub.expect(1)[0].payload for _ in range(2)]
    assert got == [b"once", b"end"]


def test_unsubscribe_stops_delivery(broker, paho_factory) -> None:
    t = uid("un")
    sub = paho_factory(broker.port)
    sub.connect()
    sub.subscribe((t, 1), (t + "/m", 1))
    sub.unsubscribe(t)
    pub = paho_factory(broker.port)
    pub.connect()
    pub.publish(t, b"gone", qos=1)
    pub.publish(t + "/m", b"marker", qos=1)
    assert sub.until_marker(t + "/m") == []


def test_connack_return_codes(broker, raw_factory) -> None:
    r = raw_factory(broker.port)
    r.send_packet(codec.Connect(client_id="x", protocol_level=3))
    assert r.read() == codec.Connack(return_code=1, session_present=False)
    assert r.closed_by_broker()
    r = raw_factory(broker.port)
    r.send_packet(codec.Connect(client_id="", clean_session=False))
    assert r.read() == codec.Connack(return_code=2, session_present=False)
    assert r.closed_by_broker()
    r = raw_factory(broker.port)
    assert r.connect("", clean=True).return_code == 0  # an id is assigned
    r.send_packet(codec.Pingreq())
    assert isinstance(r.read(), codec.Pingresp)


def test_session_takeover_disconnects_the_old_connection(broker, raw_factory) -> None:
    cid = uid("dupid")
    old = raw_factory(broker.port)
    old.connect(cid)
    new = raw_factory(broker.port)
    assert new.connect(cid).return_code == 0
    assert old.closed_by_broker()
    new.send_packet(codec.Pingreq())
    assert isinstance(new.read(), codec.Pingresp)


@pytest.mark.parametrize(
    "data",
    [
        pytest.param(codec.encode(codec.Pingreq()), id="first-packet-not-connect"),
        pytest.param(codec.encode(codec.Publish("a", b"x")), id="publish-before-connect"),
    ],
)
def test_first_packet_must_be_connect(broker, raw_factory, data: bytes) -> None:
    r = raw_factory(broker.port)
    r.send(data)
    assert r.closed_by_broker()


def test_second_connect_closes(broker, raw_factory) -> None:
    r = raw_factory(broker.port)
    r.connect(uid("two"))
    r.send_packet(codec.Connect(client_id=uid("again")))
    assert r.closed_by_broker()


@pytest.mark.skipif(not shutil.which("mosquitto_sub"), reason="mosquitto-clients is not installed")
def test_mosquitto_cli_tools(broker) -> None:
    t = uid("cli")
    port = str(broker.port)
    subprocess.run(
        ["mosquitto_pub", "-h", "127.0.0.1", "-p", port, "-t", f"{t}/r", "-m", "kept", "-r", "-q", "1"],
        check=True,
        timeout=DEADLINE,
    )
    sub = subprocess.Popen(
        [
            "mosquitto_sub",
            "-h",
            "127.0.0.1",
            "-p",
            port,
            "-t",
            f"{t}/#",
            "-q",
            "2",
            "-v",
            "-C",
            "3",
            "-W",
            str(int(DEADLINE)),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        # the retained message arrives first; once it is seen, the subscription exists
        first = sub.stdout.readline()
        assert first.strip() == f"{t}/r kept"
        for q, msg in ((2, "two"), (0, "zero")):
            subprocess.run(
                ["mosquitto_pub", "-h", "127.0.0.1", "-p", port, "-t", f"{t}/x", "-m", msg, "-q", str(q)],
                check=True,
                timeout=DEADLINE,
            )
        out, _ = sub.communicate(timeout=DEADLINE)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait()
    assert sub.returncode == 0
    assert out.splitlines() == [f"{t}/x two", f"{t}/x zero"]
    subprocess.run(
        ["mosquitto_pub", "-h", "127.0.0.1", "-p", port, "-t", f"{t}/r", "-n", "-r"],
        check=True,
        timeout=DEADLINE,
    )
