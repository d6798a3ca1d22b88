"""Node statuses on a real broker: heartbeat, seq across processes, and what a clean exit leaves behind."""

from __future__ import annotations

import subprocess
import sys
import threading

import ferhal
from ferhal.protocol import State, StatusMessage


class Collect:
    """A status handler that keeps every message (thread-safe)."""

    def __init__(self) -> None:
        self.items: list[StatusMessage] = []
        self.lock = threading.Lock()

    def __call__(self, _topic: str, msg: object) -> None:
        if isinstance(msg, StatusMessage):
            with self.lock:
                self.items.append(msg)

    def snapshot(self) -> list[StatusMessage]:
        with self.lock:
            return list(self.items)


def _serial_after(a: int, b: int) -> bool:
    """RFC 1982 serial-number order modulo 2**32 (the oracle, written out here)."""
    return 0 < (a - b) % 2**32 < 2**31


def test_heartbeat_is_five_seconds_by_default(broker, closing) -> None:
    bus = closing(ferhal.connect(broker.url, node="hb-default"))
    assert bus.heartbeat == 5.0  # docs DECISIONS: "every 5 s by default"


def test_heartbeat_republishes_the_status_retained(broker, closing, wait_for) -> None:
    bus = closing(ferhal.connect(broker.url, node="hb", heartbeat=0.2))
    watch = Collect()
    watcher = closing(ferhal.connect(broker.url))
    watcher.subscribe("ferhal/status/hb", watch)
    bus.set_status(State.ONLINE, "beating")
    wait_for(lambda: len([m for m in watch.snapshot() if m.detail == "beating"]) >= 4, what="heartbeats")
    beats = [m for m in watch.snapshot() if m.detail == "beating"]
    assert all(m.state is State.ONLINE and m.source == "hb" for m in beats)
    assert all(_serial_after(b.seq, a.seq) for a, b in zip(beats, beats[1:], strict=False))
    assert all(b.stamp > a.stamp for a, b in zip(beats, beats[1:], strict=False))
    # retained: a subscriber arriving now gets a heartbeat newer than the first publication
    late = Collect()
    closing(ferhal.connect(broker.url)).subscribe("ferhal/status/hb", late)
    wait_for(lambda: late.snapshot(), what="the retained status")
    assert late.snapshot()[0].stamp > beats[0].stamp and late.snapshot()[0].detail == "beating"


def test_heartbeat_can_be_turned_off(broker, closing, wait_for) -> None:
    bus = closing(ferhal.connect(broker.url, node="hb-off", heartbeat=0))
    watch = Collect()
    closing(ferhal.connect(broker.url)).subscribe("ferhal/status/hb-off", watch)
    bus.set_status(State.ONLINE, "one")
    marker = closing(ferhal.connect(broker.url, node="hb-marker", heartbeat=0.1))
    seen = Collect()
    closing(ferhal.connect(broker.url)).subscribe("ferhal/status/hb-marker", seen)
    marker.set_status(State.ONLINE, "tick")
    wait_for(lambda: len(seen.snapshot()) >= 6, what="six beats of the marker (0.5 s)")
    assert [m.detail for m in watch.snapshot()] == ["one"]


def test_seq_never_goes_back_when_two_processes_share_a_status_topic(broker, closing, wait_for) -> None:
    watch = Collect()
    closing(ferhal.connect(broker.url)).subscribe("ferhal/status/shared", watch)
    a = closing(ferhal.connect(broker.url, node="shared", heartbeat=0))
    b = closing(ferhal.connect(broker.url, node="shared", heartbeat=0))
    # what each publisher has seen on its topic (its handlers run after its own seq bookkeeping)
    heard = {"a": Collect(), "b": Collect()}
    a.subscribe("ferhal/status/shared", heard["a"])
    b.subscribe("ferhal/status/shared", heard["b"])
    for i in range(6):
        (a if i % 2 == 0 else b).set_status(State.ONLINE, f"step {i}")
        for who in ("a", "b"):
            wait_for(lambda i=i, w=who: any(m.detail == f"step {i}" for m in heard[w].snapshot()),
                     what=f"{who} hearing step {i}")
        wait_for(lambda i=i: any(m.detail == f"step {i}" for m in watch.snapshot()), what=f"step {i}")
    steps = [m for m in watch.snapshot() if (m.detail or "").startswith("step")]
    assert [m.detail for m in steps] == [f"step {i}" for i in range(6)]
    assert all(_serial_after(y.seq, x.seq) for x, y in zip(steps, steps[1:], strict=False)), [m.seq for m in steps]


def test_seq_of_a_restarted_node_is_after_the_last_one(broker, closing, wait_for) -> None:
    watch = Collect()
    closing(ferhal.connect(broker.url)).subscribe("ferhal/status/restarted", watch)
    with ferhal.connect(broker.url, node="restarted", heartbeat=0) as first:
        for i in range(5):
            first.set_status(State.ONLINE, f"first {i}")
    code = ("import ferhal, sys; b = ferhal.connect(sys.argv[1], node='restarted', heartbeat=0); "
            "b.set_status(1, 'second'); b.close()")
    subprocess.run([sys.executable, "-c", code, broker.url], check=True, timeout=60)
    wait_for(lambda: any(m.detail == "second" for m in watch.snapshot()), what="the second process's status")
    got = watch.snapshot()
    last_first = next(m for m in got if m.detail == "stopped")  # the first process's goodbye
    second = next(m for m in got if m.detail == "second")
    assert _serial_after(second.seq, last_first.seq), (second.seq, last_first.seq)


def _retained(broker_url: str, topic: str, closing, wait_for) -> list[object]:
    """The retained payloads on ``topic`` (raw), known complete once a later retained marker arrived."""
    got: list[object] = []
    marker: list[object] = []
    with ferhal.connect(broker_url) as pub:
        pub.publish("ferhal/test/marker", b"m", qos=1, retain=True)
    sub = closing(ferhal.connect(broker_url))
    sub.subscribe(topic, lambda _t, p: got.append(p), raw=True)
    sub.subscribe("ferhal/test/marker", lambda _t, p: marker.append(p), raw=True)
    wait_for(lambda: marker, what="the marker")
    return got


def test_a_node_that_never_went_online_leaves_no_status(broker, closing, wait_for) -> None:
    live = Collect()
    watcher = closing(ferhal.connect(broker.url))
    watcher.subscribe("ferhal/status/ghost", live)
    bus = ferhal.connect(broker.url, node="ghost", heartbeat=0)
    bus.set_status(State.FAULT, "waiting for /dev/ttyUSB0")
    wait_for(lambda: live.snapshot(), what="the fault status")
    bus.close()
    assert _retained(broker.url, "ferhal/status/ghost", closing, wait_for) == []
    assert watcher.stats.undecodable == 0  # the clearing (empty) payload is not a bad message


def test_a_node_that_ran_says_stopped(broker, closing, wait_for) -> None:
    with ferhal.connect(broker.url, node="ran", heartbeat=0) as bus:
        bus.set_status(State.ONLINE, "working")
    got = _retained(broker.url, "ferhal/status/ran", closing, wait_for)
    assert len(got) == 1
    msg = ferhal.protocol.decode(got[0])
    assert (msg.state, msg.detail, msg.source) == (State.OFFLINE, "stopped", "ran")


def test_a_broker_refusing_the_status_read_back_still_lets_the_node_connect(broker, closing, monkeypatch) -> None:
    from ferhal.bus import Bus, BusError

    original = Bus.subscribe

    def refusing(self, pattern, handler, **kw):  # what a broker whose ACL forbids the read-back answers
        if pattern.startswith("ferhal/status/"):
            raise BusError(f"broker {self.url} refused the subscription to {pattern!r}")
        return original(self, pattern, handler, **kw)

    monkeypatch.setattr(Bus, "subscribe", refusing)
    bus = closing(ferhal.connect(broker.url, node="no-readback", heartbeat=0))
    bus.set_status(State.ONLINE, "up")  # seq then follows the clock alone
    assert bus.status == (State.ONLINE, "up")


def test_a_reconnect_racing_close_says_goodbye_not_online(broker, closing, monkeypatch) -> None:
    """paho may reconnect while close() runs (close found the connection down, so it could not say goodbye):
    its on_connect must say the goodbye, not put the node's last status ("online") back, since the clean
    DISCONNECT that follows discards the will and nobody would ever correct it (seen in the multi-host
    camera-switch test, after a broker restart that restored the retained "online")."""
    from types import SimpleNamespace

    bus = ferhal.connect(broker.url, node="racing-close", heartbeat=0)
    bus.set_status(State.ONLINE, "running")
    bus.close()
    sent: list[tuple[int, str]] = []
    monkeypatch.setattr(bus, "_publish_status", lambda state, detail: sent.append((state, detail)))
    bus._on_connect(bus._client, None, None, SimpleNamespace(is_failure=False), None)  # the late reconnect
    assert sent == [(0, "stopped")]  # State.OFFLINE with close()'s default detail


def _retained_status(url: str, node: str, timeout: float = 5.0) -> StatusMessage | None:
    """The status a new subscriber is given for ``node`` (None if nothing is retained within ``timeout``)."""
    got: list[StatusMessage] = []
    done = threading.Event()

    def on(_topic: str, msg: object) -> None:
        if isinstance(msg, StatusMessage):
            got.append(msg)
            done.set()

    with ferhal.connect(url) as reader:
        reader.subscribe(f"ferhal/status/{node}", on)
        done.wait(timeout)
    return got[-1] if got else None


def test_close_while_reconnecting_says_goodbye_over_a_connection_of_its_own(broker, closing, wait_for) -> None:
    """A broker restarted with persistence restores a node's retained "online"; if the node is stopped before
    its bus reconnected (paho waits out its backoff), close() must still replace that "online" with its
    goodbye: over a short connection of its own, since the reconnecting one is down (the multi-host camera
    switch left a stopped camera "online" for ever this way)."""
    bus = ferhal.connect(broker.url, node="down-at-close", heartbeat=0, reconnect_min=30, reconnect_max=30)
    bus.set_status(State.ONLINE, "running")
    assert bus.flush(5)
    broker.kill()
    wait_for(lambda: not bus.connected, 10, "the bus to notice the broker is gone")
    broker.start()  # the same port; paho's next try is 30 s away
    restored = StatusMessage(state=State.ONLINE, detail="running", source="down-at-close", seq=7, stamp=1)
    with ferhal.connect(broker.url) as other:  # what persistence would have restored
        other.publish("ferhal/status/down-at-close", restored, qos=1, retain=True)
        assert other.flush(5)
    assert (_retained_status(broker.url, "down-at-close") or restored).state == State.ONLINE  # positive control
    bus.close()
    left = _retained_status(broker.url, "down-at-close")
    assert left is not None, "the goodbye was not published"
    assert (left.state, left.detail) == (State.OFFLINE, "stopped")
    assert left.seq != 7


def test_close_with_the_broker_gone_gives_up_within_its_timeout(broker, dead_port, wait_for) -> None:
    """No broker at close(): the goodbye cannot be said; close() says so and returns within its timeout."""
    import time

    bus = ferhal.connect(broker.url, node="gone-at-close", heartbeat=0, reconnect_min=30, reconnect_max=30)
    bus.set_status(State.ONLINE, "running")
    broker.kill()
    wait_for(lambda: not bus.connected, 10, "the bus to notice the broker is gone")
    started = time.monotonic()
    bus.close(timeout=1.0)
    assert time.monotonic() - started < 10  # generous: 1 s for the goodbye, up to 1 s for paho's loop to end
    assert bus.closed

