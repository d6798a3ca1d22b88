"""Unit tests of ferhal/broker/sessions.py (no I/O): queue-drop policy, packet ids, retained store, subscription
index and PUBLISH bytes, each checked against literal values from the MQTT 3.1.1 standard and the README's limits."""

from __future__ import annotations

import pytest

from ferhal.broker.sessions import Delivery, Inflight, Message, RetainedStore, Session, SubscriptionIndex


def _d(name: str, qos: int) -> Delivery:
    return Delivery(Message(f"t/{name}", name.encode(), qos), qos)


def _names(s: Session) -> list[str]:
    return [d.message.payload.decode() for d in s.queue]


# --------------------------------------------------------------------------- defaults (README "[limits]")


def test_defaults_are_the_documented_limits() -> None:
    """README: max_queued_messages = 1000, max_inflight = 20, max_retained = 100000; a Delivery starts unsent."""
    s = Session("c", True)
    assert (s.max_queued, s.max_inflight, s.dropped, s.stored, len(s.queue), len(s.inflight)) == (1000, 20, 0, False,
                                                                                                   0, 0)
    assert RetainedStore().max_messages == 100000
    d = Delivery(Message("a", b"x", 1), 1)
    assert (d.retain, d.rid, d.pid, d.state) == (False, 0, 0, "queued")


def test_default_queue_takes_exactly_1000() -> None:
    s = Session("c", False)
    assert [s.enqueue(_d(str(i), 1)) for i in range(1000)] == [0] * 1000
    assert s.enqueue(_d("over", 1)) == 1
    assert len(s.queue) == 1000 and s.dropped == 1


# --------------------------------------------------------------------------- queue-drop policy


def test_queue_accepts_up_to_max_then_refuses_a_qos1_when_no_qos0_is_queued() -> None:
    s = Session("c", False, max_queued=3)
    assert [s.enqueue(_d(n, 1)) for n in ("a", "b", "c")] == [0, 0, 0]
    assert s.dropped == 0
    assert s.enqueue(_d("d", 2)) == 1  # full of QoS 1: the newcomer is the one dropped
    assert s.enqueue(_d("e", 0)) == 1
    assert _names(s) == ["a", "b", "c"]
    assert s.dropped == 2


def test_full_queue_drops_the_oldest_qos0_first_and_keeps_qos1_and_qos2() -> None:
    s = Session("c", False, max_queued=4)
    for name, qos in (("q1a", 1), ("q0a", 0), ("q2a", 2), ("q0b", 0)):
        assert s.enqueue(_d(name, qos)) == 0
    assert s.enqueue(_d("q1b", 1)) == 1  # the oldest QoS 0 ("q0a") goes, the QoS 1 is kept
    assert _names(s) == ["q1a", "q2a", "q0b", "q1b"]
    assert s.enqueue(_d("q0c", 0)) == 1  # a QoS 0 newcomer also displaces the oldest QoS 0
    assert _names(s) == ["q1a", "q2a", "q1b", "q0c"]
    assert s.enqueue(_d("q2b", 2)) == 1
    assert _names(s) == ["q1a", "q2a", "q1b", "q2b"]
    assert s.enqueue(_d("q1c", 1)) == 1  # no QoS 0 left: refused, the queue unchanged
    assert _names(s) == ["q1a", "q2a", "q1b", "q2b"]
    assert s.dropped == 4


def test_qos0_count_follows_popleft() -> None:
    s = Session("c", False, max_queued=2)
    s.enqueue(_d("a", 0))
    s.enqueue(_d("b", 1))
    assert s.popleft().message.payload == b"a"  # the queued QoS 0 left through popleft
    assert s.enqueue(_d("c", 1)) == 0
    assert s.enqueue(_d("d", 1)) == 1  # nothing QoS 0 remains to drop: refused
    assert _names(s) == ["b", "c"]
    assert s.popleft().message.payload == b"b"  # a QoS 1 popleft leaves the (zero) QoS 0 count alone
    assert s.enqueue(_d("e", 0)) == 0
    assert s.enqueue(_d("f", 1)) == 1  # now the QoS 0 "e" is dropped for it
    assert _names(s) == ["c", "f"]
    assert s.enqueue(_d("g", 1)) == 1
    assert _names(s) == ["c", "f"] and len(s.queue) == 2


def test_the_drop_counter_only_counts_drops() -> None:
    s = Session("c", False, max_queued=1)
    assert s.enqueue(_d("a", 0)) == 0 and s.dropped == 0
    assert s.enqueue(_d("b", 0)) == 1 and s.dropped == 1
    assert s.enqueue(_d("c", 0)) == 1 and s.dropped == 2
    assert _names(s) == ["c"]


# --------------------------------------------------------------------------- packet identifiers (spec 2.3.1)


def test_packet_ids_count_from_1_and_wrap_from_65535_to_1_never_0() -> None:
    s = Session("c", True)
    ids = [s.next_packet_id() for _ in range(65535)]
    assert ids[:3] == [1, 2, 3] and ids[-1] == 65535
    assert 0 not in ids and len(set(ids)) == 65535
    assert [s.next_packet_id() for _ in range(2)] == [1, 2]


def test_wrapped_packet_ids_skip_those_still_in_flight() -> None:
    s = Session("c", True)
    for _ in range(65533):
        s.next_packet_id()
    d = _d("x", 1)
    for pid in (65535, 1, 2, 4):
        s.inflight[pid] = Inflight(d, "publish")
    assert [s.next_packet_id() for _ in range(3)] == [65534, 3, 5]


def test_the_only_free_id_is_found_even_as_the_last_candidate() -> None:
    s = Session("c", True)
    d = _d("x", 1)
    for pid in range(1, 65535):
        s.inflight[pid] = Inflight(d, "publish")
    assert s.next_packet_id() == 65535  # the 65535th id tried from a fresh counter


def test_no_free_id_is_an_error_after_one_full_cycle() -> None:
    s = Session("c", True)
    d = _d("x", 1)
    for pid in range(1, 65536):
        s.inflight[pid] = Inflight(d, "publish")
    with pytest.raises(RuntimeError, match="no free packet identifier"):
        s.next_packet_id()
    s.inflight.clear()
    assert s.next_packet_id() == 1  # exactly one cycle was used up: the counter is back where it started


# --------------------------------------------------------------------------- PUBLISH bytes (spec 3.3)

# "a/b", payload "hi", packet id 10: remaining length 3+2 (topic) + 2 (id) + 2 = 9; first byte 0x30 | dup<<3 |
# qos<<1 | retain.
_Q = b"\x00\x03a/b\x00\x0ahi"


@pytest.mark.parametrize(
    ("qos", "retain", "dup", "expected"),
    [
        (1, False, False, b"\x32\x09" + _Q),
        (1, False, True, b"\x3a\x09" + _Q),
        (1, True, False, b"\x33\x09" + _Q),
        (1, True, True, b"\x3b\x09" + _Q),
        (2, False, False, b"\x34\x09" + _Q),
        (2, False, True, b"\x3c\x09" + _Q),
        (2, True, False, b"\x35\x09" + _Q),
        (2, True, True, b"\x3d\x09" + _Q),
    ],
)
def test_publish_packet_literal_bytes(qos: int, retain: bool, dup: bool, expected: bytes) -> None:
    s = Session("c", True)
    assert s.publish_packet(Delivery(Message("a/b", b"hi", qos), qos, retain), 10, dup) == expected


def test_one_message_encodes_all_eight_qos_retain_dup_variants_without_mixing_them() -> None:
    """The fixed header is built once per (qos, retain, dup): each variant must still get its own first byte."""
    m = Message("a/b", b"hi", 2)
    s = Session("c", True)
    seen = {}
    for _round in range(2):  # the second round is served from the per-message header cache
        for qos in (1, 2):
            for retain in (False, True):
                for dup in (False, True):
                    data = s.publish_packet(Delivery(m, qos, retain), 10, dup)
                    assert data[1:] == b"\x09" + _Q
                    seen.setdefault((qos, retain, dup), set()).add(data[0])
    assert seen == {(1, False, False): {0x32}, (1, False, True): {0x3A}, (1, True, False): {0x33},
                    (1, True, True): {0x3B}, (2, False, False): {0x34}, (2, False, True): {0x3C},
                    (2, True, False): {0x35}, (2, True, True): {0x3D}}


def test_qos0_packets() -> None:
    m = Message("a/b", b"hi", 0)
    s = Session("c", True)
    plain = s.publish_packet(Delivery(m, 0), None)
    assert plain == b"\x30\x07\x00\x03a/bhi"  # no packet id at QoS 0
    assert s.publish_packet(Delivery(m, 0), None) is plain  # built once, shared by every QoS 0 subscriber
    assert m.qos0_packet() is plain
    assert s.publish_packet(Delivery(m, 0, retain=True), None) == b"\x31\x07\x00\x03a/bhi"
    assert m.packet(0, False, True, None) == b"\x30\x07\x00\x03a/bhi"  # DUP is 0 for every QoS 0 message


def test_two_byte_remaining_length_and_given_topic_bytes() -> None:
    payload = bytes(range(200))
    m = Message("a/b", payload, 1, topic_bytes=b"\x00\x03a/b")
    assert m.topic_bytes == b"\x00\x03a/b" and m.retain is False
    # 5 + 2 + 200 = 207 = 0x4f + 0x80 * 1: two bytes, 0xcf 0x01 (spec table 2.4)
    assert m.packet(1, False, False, 65535) == b"\x32\xcf\x01\x00\x03a/b\xff\xff" + payload
    assert Message("ü", b"", 1).topic_bytes == b"\x00\x02\xc3\xbc"


# --------------------------------------------------------------------------- retained store (spec 3.3.1.3)


def test_retained_store_keeps_the_last_message_per_topic() -> None:
    r = RetainedStore()
    assert r.put(Message("a/b", b"1", 0, True)) is True
    assert r.put(Message("a/b", b"2", 1, True)) is True
    assert [m.payload for m in r.matching("a/b")] == [b"2"] and len(r) == 1


def test_empty_retained_payload_deletes_and_is_not_stored() -> None:
    """MQTT-3.3.1-10/11: a zero-byte retained message removes the topic's retained message and is not kept."""
    r = RetainedStore(max_messages=5)
    r.put(Message("a/b", b"x", 0, True))
    r.put(Message("a/c", b"y", 0, True))
    assert r.put(Message("a/b", b"", 0, True)) is True
    assert r.matching("a/b") == [] and [m.payload for m in r.matching("a/#")] == [b"y"] and len(r) == 1
    assert r.put(Message("new", b"", 0, True)) is True  # clearing an absent topic: nothing to do, nothing kept
    assert len(r) == 1 and r.matching("new") == []


def test_full_retained_store_replaces_an_existing_topic_but_refuses_a_new_one() -> None:
    r = RetainedStore(max_messages=2)
    assert r.put(Message("a", b"1", 0, True)) is True
    assert r.put(Message("b", b"1", 0, True)) is True
    assert r.put(Message("c", b"1", 0, True)) is False  # full: the new topic is not kept
    assert r.matching("c") == [] and len(r) == 2
    assert r.put(Message("a", b"2", 0, True)) is True  # full, but replacing an existing topic is allowed
    assert [m.payload for m in r.matching("a")] == [b"2"] and len(r) == 2
    assert r.put(Message("b", b"", 0, True)) is True  # a clear makes room
    assert r.put(Message("c", b"3", 0, True)) is True
    assert sorted(m.topic for m in r.matching("#")) == ["a", "c"]


def test_max_retained_one() -> None:
    r = RetainedStore(max_messages=1)
    assert r.put(Message("x", b"1", 0, True)) is True
    assert r.put(Message("y", b"1", 0, True)) is False
    assert [m.topic for m in r.matching("+")] == ["x"]


def test_retained_matching_by_filter() -> None:
    r = RetainedStore()
    for t in ("a/b", "a/c", "a/b/c", "$SYS/x", "b"):
        r.put(Message(t, b"p", 0, True))
    assert sorted(m.topic for m in r.matching("a/+")) == ["a/b", "a/c"]
    assert sorted(m.topic for m in r.matching("a/#")) == ["a/b", "a/b/c", "a/c"]
    assert sorted(m.topic for m in r.matching("#")) == ["a/b", "a/b/c", "a/c", "b"]  # not "$SYS/x" (4.7.2)
    assert [m.topic for m in r.matching("$SYS/x")] == ["$SYS/x"]
    assert [m.topic for m in r.matching("a/b")] == ["a/b"]
    assert r.matching("a") == [] and r.matching("a/x/+") == []


# --------------------------------------------------------------------------- subscription index and its cache


def test_no_delivery_after_unsubscribe_once_the_cache_was_filled() -> None:
    idx = SubscriptionIndex()
    idx.add("a/+", "c1", 1)
    idx.add("a/b", "c2", 0)  # the positive control: still subscribed after c1 leaves
    assert idx.match("a/b") == {"c1": 1, "c2": 0}  # fills the cache for "a/b"
    assert idx.remove("a/+", "c1") is True
    assert idx.match("a/b") == {"c2": 0}
    assert idx.remove("a/+", "c1") is False  # gone already
    assert idx.remove("never", "c2") is False
    assert idx.match("a/b") == {"c2": 0} and len(idx) == 1


def test_a_new_subscription_is_seen_after_the_cache_was_filled() -> None:
    idx = SubscriptionIndex()
    assert idx.match("a/b") == {}
    idx.add("#", "c1", 2)
    assert idx.match("a/b") == {"c1": 2}
    idx.add("#", "c1", 0)  # re-subscribing replaces the granted QoS (spec MQTT-3.8.4-3)
    assert idx.match("a/b") == {"c1": 0} and len(idx) == 1


def test_overlapping_subscriptions_give_one_delivery_at_the_highest_qos() -> None:
    """MQTT-3.3.5-1: deliver respecting the maximum QoS of all the matching subscriptions (once per client)."""
    idx = SubscriptionIndex()
    idx.add("a/#", "c1", 0)
    idx.add("a/+", "c1", 2)
    idx.add("a/b", "c1", 1)
    idx.add("a/b", "c2", 1)
    idx.add("#", "c2", 0)
    assert idx.match("a/b") == {"c1": 2, "c2": 1}
    assert idx.match("a") == {"c1": 0, "c2": 0}  # only "a/#" and "#" match the parent level
    assert idx.match("a/b/c") == {"c1": 0, "c2": 0}
    assert idx.match("$SYS/a") == {}  # '#' does not reach '$' topics (4.7.2)
    assert len(idx) == 5


def test_cache_results_are_reused_and_bounded_by_topic_count() -> None:
    idx = SubscriptionIndex()
    idx.add("#", "c1", 0)
    first = idx.match("t/0")
    assert idx.match("t/0") is first  # cached
    for i in range(1, SubscriptionIndex.MAX_CACHED_TOPICS):
        idx.match(f"t/{i}")
    assert len(idx._cache) == 10_000 == SubscriptionIndex.MAX_CACHED_TOPICS
    assert idx.match("t/0") is first  # at the bound, still cached
    idx.match("t/new")  # one topic more: the cache starts again
    assert len(idx._cache) == 1
    again = idx.match("t/0")
    assert again == {"c1": 0} and again is not first


def test_cache_is_bounded_by_client_entries() -> None:
    idx = SubscriptionIndex()
    for c in range(20):
        idx.add("#", f"c{c}", 0)
    assert SubscriptionIndex.MAX_CACHED_ENTRIES == 100_000
    first = idx.match("t/0")
    for i in range(1, 5000):  # 5000 topics x 20 clients = 100,000 entries: exactly the bound
        idx.match(f"t/{i}")
    assert idx.match("t/0") is first and len(idx._cache) == 5000
    idx.match("t/5000")  # 20 entries more than the bound: the cache starts again
    assert len(idx._cache) == 1 and idx.match("t/0") is not first


def test_first_sends_are_not_duplicates() -> None:
    """MQTT-3.3.1-1/2: DUP is 0 on a first delivery attempt; the server's first send passes no ``dup``."""
    s = Session("c", True)
    assert s.publish_packet(Delivery(Message("a/b", b"hi", 1), 1), 10) == b"\x32\x09" + _Q


def test_per_message_records_take_no_stray_attributes() -> None:
    """Delivery and Inflight are slotted (one per queued message, 1000 per client): a misspelt field is an error."""
    d = _d("x", 1)
    with pytest.raises(AttributeError):
        d.sate = "publish"  # type: ignore[attr-defined]
    with pytest.raises(AttributeError):
        Inflight(d, "publish").stat = "pubrel"  # type: ignore[attr-defined]
