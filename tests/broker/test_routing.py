"""Wildcard routing at scale: a subscription tree (cost by topic levels, not by number of filters) and
routing in bounded slices, so a flood of new topics cannot stall another client's CONNECT."""

from __future__ import annotations

import random
import threading
import time

import pytest
from broker_helpers import Raw, uid

from ferhal.broker import codec
from ferhal.broker.sessions import SubscriptionIndex
from ferhal.broker.topics import matches

SPEC_CASES = [  # spec 4.7.1.2 / 4.7.1.3 / 4.7.2 examples
    ("sport/tennis/player1/#", "sport/tennis/player1", True),
    ("sport/tennis/player1/#", "sport/tennis/player1/ranking", True),
    ("sport/tennis/player1/#", "sport/tennis/player1/score/wimbledon", True),
    ("sport/#", "sport", True),
    ("sport/tennis/+", "sport/tennis/player1", True),
    ("sport/tennis/+", "sport/tennis/player1/ranking", False),
    ("sport/+", "sport", False),
    ("sport/+", "sport/", True),
    ("+/+", "/finance", True),
    ("/+", "/finance", True),
    ("+", "/finance", False),
    ("#", "$SYS/uptime", False),
    ("+/monitor/Clients", "$SYS/monitor/Clients", False),
    ("$SYS/#", "$SYS/monitor/Clients", True),
    ("$SYS/monitor/+", "$SYS/monitor/Clients", True),
]


@pytest.mark.parametrize(("flt", "topic", "expected"), SPEC_CASES)
def test_index_matches_the_spec_examples(flt: str, topic: str, expected: bool) -> None:
    idx = SubscriptionIndex()
    idx.add(flt, "c", 1)
    idx.add("unrelated/+/x", "other", 0)
    assert idx.match(topic) == ({"c": 1} if expected else {})


def test_index_agrees_with_matches_and_takes_the_max_qos() -> None:
    rng = random.Random(12)
    levels = ["a", "b", "", "$x"]
    filters = set()
    for _ in range(300):
        parts = [rng.choice(levels + ["+"]) for _ in range(rng.randint(1, 4))]
        if rng.random() < 0.3:
            parts.append("#")
        filters.add("/".join(parts))
    idx = SubscriptionIndex()
    subs = [(f, f"c{i % 7}", i % 3) for i, f in enumerate(sorted(filters))]
    for f, c, q in subs:
        idx.add(f, c, q)
    for f, c, _ in subs[::5]:  # removing leaves the rest intact
        assert idx.remove(f, c)
    kept = [s for i, s in enumerate(subs) if i % 5]
    for _ in range(500):
        topic = "/".join(rng.choice(levels) for _ in range(rng.randint(1, 5)))
        want: dict[str, int] = {}
        for f, c, q in kept:
            if matches(f, topic):
                want[c] = max(want.get(c, -1), q)
        assert idx.match(topic) == want, topic
    assert len(idx) == len(kept)


def test_flood_of_new_topics_does_not_stall_a_connect(ferhal_factory) -> None:
    b = ferhal_factory()
    sub = Raw(b.port)
    sub.connect(uid("wild"))
    filters = [(f"w/{i}/+/x", 0) for i in range(2000)]  # 2,000 wildcard filters, none matching the flood
    for start in range(0, 2000, 500):
        sub.send_packet(codec.Subscribe(1 + start, filters[start : start + 500]))
        assert isinstance(sub.read(), codec.Suback)
    sub.send_packet(codec.Subscribe(9999, [("w/0/0", 0)]))  # ...but this one: the flood's first message
    assert isinstance(sub.read(), codec.Suback)
    flooder = Raw(b.port)
    flooder.connect(uid("flood"))
    blob = b"".join(codec.encode(codec.Publish(f"w/{i % 2000}/{i}", b"p", qos=0)) for i in range(60000))
    t = threading.Thread(target=flooder.send, args=(blob,), daemon=True)
    t.start()
    first = sub.read(timeout=30)  # the positive control: the flood is being routed before the CONNECTs
    assert isinstance(first, codec.Publish) and first.topic == "w/0/0", first
    worst = 0.0
    for _ in range(3):
        start = time.monotonic()
        c = Raw(b.port)
        assert c.connect(uid("late")).return_code == 0
        worst = max(worst, time.monotonic() - start)
        c.close()
    t.join(60)
    assert worst < 2.0, f"CONNACK took {worst:.2f} s during the flood"
    flooder.send_packet(codec.Pingreq())
    assert isinstance(flooder.read(timeout=60), codec.Pingresp)  # and the flood was all read
    for r in (sub, flooder):
        r.close()


def test_fan_out_flood_is_routed_in_slices(ferhal_factory) -> None:
    """Each message goes to 64 subscribers: one read of the flood is over a million deliveries of work,
    which must not all happen before the loop serves a new client's CONNECT."""
    b = ferhal_factory()
    subs = []
    for _ in range(64):
        r = Raw(b.port)
        r.connect(uid("fan"))
        r.send_packet(codec.Subscribe(1, [("fan/#", 0)]))
        assert isinstance(r.read(), codec.Suback)
        subs.append(r)
    flooder = Raw(b.port)
    flooder.connect(uid("flood"))
    blob = b"".join(codec.encode(codec.Publish("fan/x", b"", qos=0)) for _ in range(20000))
    t = threading.Thread(target=flooder.send, args=(blob,), daemon=True)
    t.start()
    time.sleep(0.05)
    start = time.monotonic()
    c = Raw(b.port)
    assert c.connect(uid("late")).return_code == 0
    took = time.monotonic() - start
    c.close()
    t.join(60)
    flooder.send_packet(codec.Pingreq())
    assert isinstance(flooder.read(timeout=60), codec.Pingresp)
    for r in [*subs, flooder]:
        r.close()
    assert took < 1.0, f"CONNACK took {took:.2f} s during the fan-out flood"


def test_match_cache_is_bounded_by_what_it_holds_not_by_topics() -> None:
    """The cache of recent topics' results counted topics only: with 300 clients on '#', 10,000 new topics
    kept 3 million client entries (about 100 MB). It is bounded by the entries it holds."""
    import tracemalloc

    idx = SubscriptionIndex()
    for i in range(300):
        idx.add("#", f"client-{i}", 0)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        for i in range(10_000):
            assert len(idx.match(f"flood/{i}")) == 300
        held = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    assert held < 16 * 1024 * 1024, f"{held / 1e6:.0f} MB held by the match cache"
