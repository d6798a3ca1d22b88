"""Protocol messages over the bus: every kind, bad payloads, node status, the will."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

import ferhal
from ferhal import Expression
from ferhal.protocol import (
    Encoding,
    ExpressionMessage,
    FrameMessage,
    ProtocolError,
    State,
    StatusMessage,
    encode,
)


def _connect(broker, closing, node=None, **kw):
    kw.setdefault("reconnect_min", 0.1)
    kw.setdefault("reconnect_max", 0.5)
    return closing(ferhal.connect(broker.url, node=node, **kw))


MESSAGES = [
    ExpressionMessage(category=Expression.HAPPY, source="esr9", seq=7, stamp=1_700_000_000_000_000,
                      confidence=0.875),
    ExpressionMessage(category=Expression.CONTEMPT, source="esr9", seq=2**32 - 1, stamp=1,
                      confidence=0.5, votes=(0, 1, 2, 3, 4, 5, 6, 7), scores=(0.125,) * 8, valence=-0.25,
                      arousal=0.75, face=(10, 20, 30, 40), frame=99, raw=Expression.ANGER),
    FrameMessage(width=4, height=2, encoding=Encoding.BGR8, data=bytes(range(24)), source="cam0", seq=1,
                 stamp=2),
    FrameMessage(width=640, height=480, encoding=Encoding.JPEG, data=b"\xff\xd8" + bytes(50_000),
                 source="cam1", seq=3, stamp=4),
    StatusMessage(state=State.FAULT, detail="serial port /dev/ttyUSB0 lost", source="icub", seq=5, stamp=6),
    StatusMessage(state=State.ONLINE, source="pepper", seq=0, stamp=7),
]


def test_every_kind_round_trips(broker, closing) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    stream = sub.messages("kinds/#", timeout=10)
    for i, m in enumerate(MESSAGES):
        pub.publish(f"kinds/{i}", m, qos=1)
    got = [next(stream) for _ in MESSAGES]
    assert got == [(f"kinds/{i}", m) for i, m in enumerate(MESSAGES)]
    assert [type(m) for _, m in got] == [type(m) for m in MESSAGES]


def test_bytes_and_messages_are_the_same_on_the_wire(broker, closing) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    decoded = sub.messages("w", timeout=10)
    raw = sub.messages("w", timeout=10, raw=True)
    pub.publish("w", encode(MESSAGES[0]))
    pub.publish("w", MESSAGES[0])
    assert [next(decoded) for _ in range(2)] == [("w", MESSAGES[0])] * 2
    assert [next(raw) for _ in range(2)] == [("w", encode(MESSAGES[0]))] * 2


def test_publishing_a_non_message_is_a_protocol_error(broker, closing) -> None:
    pub = _connect(broker, closing)
    with pytest.raises(ProtocolError, match="cannot encode dict: not a protocol v1 message"):
        pub.publish("x", {"kind": 1})
    with pytest.raises(ProtocolError, match="cannot encode str: not a protocol v1 message"):
        pub.publish("x", "text is not a message")
    assert pub.stats.published == 0  # nothing went out


def test_undecodable_payloads_are_counted_not_delivered(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    stream = sub.messages("bad", timeout=10)
    raw_seen = sub.messages("bad", timeout=10, raw=True)
    bad = [b"", b"\xff", b"not cbor at all", encode(MESSAGES[0]) + b"\x00", b"\xa1\x00\x09"]
    for payload in bad:
        pub.publish("bad", payload, qos=1)
    pub.publish("bad", MESSAGES[1], qos=1)
    # all six arrived, unchanged, in order
    assert [next(raw_seen) for _ in range(len(bad) + 1)] == [("bad", p) for p in [*bad, encode(MESSAGES[1])]]
    assert next(stream) == ("bad", MESSAGES[1])  # the good one, and only it
    assert stream.get(timeout=0.05) is None
    assert sub.stats.undecodable == len(bad) and sub.stats["undecodable"] == len(bad)
    assert sub.stats.received == len(bad) + 1
    assert sub.connected


def test_status_is_retained_and_close_publishes_offline(broker, closing) -> None:
    node = ferhal.connect(broker.url, node="icub-driver")
    own = node.messages("ferhal/status/icub-driver", timeout=10)
    node.set_status(State.ONLINE, "face board on /dev/ttyUSB0")
    node.set_status(State.FAULT, "serial port lost")
    # the broker has both once they come back to us (order across connections is not defined)
    assert [m.state for _, m in (next(own), next(own))] == [State.ONLINE, State.FAULT]
    watcher = _connect(broker, closing)
    # a late subscriber gets the retained status: the newest one
    topic, msg = watcher.messages("ferhal/status/+", timeout=10).__next__()
    assert topic == "ferhal/status/icub-driver"
    assert (msg.state, msg.detail, msg.source) == (State.FAULT, "serial port lost", "icub-driver")
    assert node.status == (State.FAULT, "serial port lost")
    stream = watcher.messages("ferhal/status/icub-driver", timeout=10)
    next(stream)  # the retained fault again, for this new subscription
    node.close()
    _, offline = next(stream)
    assert offline.state == State.OFFLINE and offline.source == "icub-driver"
    assert offline.seq > msg.seq  # per-node numbering goes up
    late = _connect(broker, closing).messages("ferhal/status/icub-driver", timeout=10)
    assert next(late)[1].state == State.OFFLINE  # retained


def test_status_seq_counts_up_per_node(broker, closing) -> None:
    node = _connect(broker, closing, node="counter")
    watcher = _connect(broker, closing)
    stream = watcher.messages("ferhal/status/counter", timeout=10)
    for i in range(5):
        node.set_status(State.ONLINE, f"step {i}")
    got = [next(stream)[1] for _ in range(5)]
    assert [m.detail for m in got] == [f"step {i}" for i in range(5)]
    seqs = [m.seq for m in got]
    assert seqs == list(range(seqs[0], seqs[0] + 5))


def test_status_comes_back_after_broker_restart(broker, closing, wait_for) -> None:
    node = _connect(broker, closing, node="sturdy")
    node.set_status(State.ONLINE, "ok")
    broker.kill()  # mosquitto runs without persistence: the retained status is gone with it
    wait_for(lambda: not node.connected, what="the node to notice")
    broker.start()
    wait_for(lambda: node.connected, timeout=15, what="the node to reconnect")
    watcher = _connect(broker, closing)
    _, msg = next(watcher.messages("ferhal/status/sturdy", timeout=10))
    assert (msg.state, msg.detail) == (State.ONLINE, "ok")


VICTIM = textwrap.dedent(
    """
    import sys, time
    import ferhal
    from ferhal.protocol import State
    bus = ferhal.connect(sys.argv[1], node="victim")
    bus.set_status(State.ONLINE, "about to be killed")
    print("ready", flush=True)
    time.sleep(120)
    """
)


def test_will_makes_a_killed_node_offline(broker, closing) -> None:
    watcher = _connect(broker, closing)
    stream = watcher.messages("ferhal/status/victim", timeout=15)
    proc = subprocess.Popen([sys.executable, "-c", VICTIM, broker.url], stdout=subprocess.PIPE)
    try:
        _, online = next(stream)
        assert (online.state, online.detail) == (State.ONLINE, "about to be killed")
        proc.kill()  # SIGKILL: no goodbye, the broker must send the will
        proc.wait(timeout=10)
        _, will = next(stream)
        assert will.state == State.OFFLINE and will.source == "victim"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    late = _connect(broker, closing).messages("ferhal/status/victim", timeout=10)
    assert next(late)[1].state == State.OFFLINE  # the will was retained


def test_bad_status_arguments(broker, closing) -> None:
    node = _connect(broker, closing, node="picky")
    with pytest.raises(ferhal.ConfigError, match="state 7"):
        node.set_status(7, "x")
    with pytest.raises(ferhal.ConfigError, match="256"):
        node.set_status(State.ONLINE, "x" * 257)


def test_subscribe_and_set_status_while_the_broker_is_down(broker, closing, wait_for) -> None:
    node = _connect(broker, closing, node="patient")
    node.set_status(State.ONLINE, "before")
    broker.kill()
    wait_for(lambda: not node.connected, what="the node to notice")
    stream = node.messages("late/+", timeout=10, raw=True)  # registered now, sent on reconnect
    node.set_status(State.FAULT, "during the outage")  # remembered, published on reconnect
    broker.start()
    wait_for(lambda: node.connected, timeout=15, what="the node to reconnect")
    watcher = _connect(broker, closing)
    _, msg = next(watcher.messages("ferhal/status/patient", timeout=10))
    assert (msg.state, msg.detail) == (State.FAULT, "during the outage")
    pub = _connect(broker, closing)
    for _ in range(200):  # the resubscription follows CONNACK asynchronously: publish until it lands
        pub.publish("late/x", b"hello", qos=1)
        item = stream.get(timeout=0.05)
        if item is not None:
            break
    assert item == ("late/x", b"hello")


def test_a_status_set_while_close_says_goodbye_does_not_outlive_it(broker, closing) -> None:
    """Another thread's set_status landing inside close() (after the goodbye, before the disconnect)
    must not leave the node retained as online: close() is the last word."""
    node = ferhal.connect(broker.url, node="racy-node")
    node.set_status(State.ONLINE, "working")
    flush = node.flush

    def flush_with_a_late_status(timeout: float = 2.0) -> bool:
        node.set_status(State.ONLINE, "a late report from another thread")
        return flush(timeout)

    node.flush = flush_with_a_late_status  # type: ignore[method-assign]
    node.close()
    late = _connect(broker, closing).messages("ferhal/status/racy-node", timeout=10)
    msg = next(late)[1]
    assert (msg.state, msg.detail) == (State.OFFLINE, "stopped")
