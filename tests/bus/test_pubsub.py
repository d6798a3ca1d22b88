"""The bus client against a real broker (mosquitto, and ferhal-broker once merged)."""

from __future__ import annotations

import threading
import time

import pytest

import ferhal
from ferhal.bus import Bus, BusError


def _connect(broker, closing, node=None, **kw) -> Bus:
    kw.setdefault("reconnect_min", 0.1)
    kw.setdefault("reconnect_max", 0.5)
    return closing(ferhal.connect(broker.url, node=node, **kw))


class Collector:
    """A handler that remembers what it got, thread-safely."""

    def __init__(self) -> None:
        self.got: list[tuple[str, object]] = []
        self.lock = threading.Lock()
        self.threads: set[str] = set()

    def __call__(self, topic: str, message: object) -> None:
        with self.lock:
            self.got.append((topic, message))
            self.threads.add(threading.current_thread().name)

    def topics(self) -> list[str]:
        with self.lock:
            return [t for t, _ in self.got]


def test_raw_bytes_round_trip(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    got = Collector()
    sub.subscribe("t/raw", got, raw=True)
    pub.publish("t/raw", b"\x00\x01hello")
    pub.publish("t/raw", bytearray(b"second"), qos=1)
    wait_for(lambda: len(got.got) == 2, what="two raw messages")
    assert got.got == [("t/raw", b"\x00\x01hello"), ("t/raw", b"second")]
    assert all(name != threading.current_thread().name for name in got.threads)
    assert pub.stats.published == 2 and sub.stats.received == 2


def test_wildcards(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    plus, hash_, exact = Collector(), Collector(), Collector()
    sub.subscribe("ferhal/+/icub", plus, raw=True)
    sub.subscribe("ferhal/#", hash_, raw=True)
    sub.subscribe("ferhal/expressions/pepper", exact, raw=True)
    topics = ["ferhal/expressions/icub", "ferhal/status/icub", "ferhal/expressions/pepper", "other/x",
              "ferhal/a/b/icub", "ferhal"]
    for t in topics:
        pub.publish(t, t.encode())
    done = sub.messages("done", raw=True)
    pub.publish("done", b"")
    assert done.get(timeout=10) is not None
    wait_for(lambda: len(hash_.got) == 5, what="all ferhal/# messages")
    assert plus.topics() == ["ferhal/expressions/icub", "ferhal/status/icub"]
    assert hash_.topics() == [t for t in topics if t.startswith("ferhal")]
    assert exact.topics() == ["ferhal/expressions/pepper"]
    assert all(t.encode() == m for t, m in hash_.got)


def test_messages_iterator_and_idle_timeout(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    stream = sub.messages("it/+", timeout=0.5, raw=True)
    for i in range(5):
        pub.publish(f"it/{i % 2}", bytes([i]), qos=1)
    # all five queued first, so a slow delivery on a busy machine cannot end the iteration early
    wait_for(lambda: stream.received == 5, what="five messages received")
    got = list(stream)  # ends after 0.5 s without a message
    assert got == [(f"it/{i % 2}", bytes([i])) for i in range(5)]
    stream.close()
    probe = sub.messages("it/+", raw=True)
    pub.publish("it/0", b"late", qos=1)
    assert probe.get(timeout=10) == ("it/0", b"late")  # the client got it...
    assert stream.received == 5  # ...the closed stream did not (its count stopped at 5)...
    assert stream.get(timeout=0) is None  # ...and holds nothing


def test_bounded_queue_drops_oldest_and_counts(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    stream = sub.messages("q", maxsize=3, raw=True)
    for i in range(10):
        pub.publish("q", bytes([i]), qos=1)
    wait_for(lambda: stream.received == 10, what="ten messages received")
    assert [stream.get(0)[1] for _ in range(3)] == [bytes([7]), bytes([8]), bytes([9])]
    # a positive control, not a quiet window: the next message out is a new one, never an older one kept
    pub.publish("q", bytes([10]), qos=1)
    assert stream.get(timeout=10) == ("q", bytes([10]))
    assert stream.dropped == 7 and sub.stats.dropped == 7


def test_latest_really_drops_stale_messages(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    latest = sub.latest("frames/cam0", raw=True)
    assert latest.get(timeout=0.05) is None
    for i in range(50):
        pub.publish("frames/cam0", i.to_bytes(2, "big"))
    wait_for(lambda: latest.received == 50, what="fifty frames received")
    assert latest.get(timeout=1) == ("frames/cam0", (49).to_bytes(2, "big"))
    assert latest.dropped == 49
    # the 49 older ones are gone, not queued: the next get after a new frame is that frame (positive control)
    pub.publish("frames/cam0", b"\xff\xff")
    assert latest.get(timeout=10) == ("frames/cam0", b"\xff\xff")


def test_handler_exception_is_counted_and_survived(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    good = Collector()

    def bad(topic: str, message: object) -> None:
        raise RuntimeError("handler bug")

    sub.subscribe("h", bad, raw=True)
    sub.subscribe("h", good, raw=True)
    for i in range(3):
        pub.publish("h", bytes([i]))
    wait_for(lambda: len(good.got) == 3, what="the good handler to get all three")
    assert sub.stats.handler_errors == 3
    assert sub.connected


def test_cancel_stops_the_handler(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    a, b = Collector(), Collector()
    sa = sub.subscribe("c", a, raw=True)
    sub.subscribe("c", b, raw=True)
    pub.publish("c", b"1", qos=1)
    wait_for(lambda: len(a.got) == 1 and len(b.got) == 1, what="both handlers")
    sa.cancel()
    pub.publish("c", b"2", qos=1)
    wait_for(lambda: len(b.got) == 2, what="second message")
    assert a.topics() == ["c"]


def test_reconnect_and_resubscribe_after_broker_restart(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    got = Collector()
    sub.subscribe("r/+", got, raw=True)
    stream = sub.messages("s", raw=True)
    broker.kill()
    wait_for(lambda: not sub.connected, what="the client to notice the broker is gone")
    assert not sub.publish("r/x", b"lost")  # QoS 0 while down: not sent, counted
    assert sub.stats.publish_failed == 1
    broker.start()  # same port
    wait_for(lambda: sub.connected, timeout=15, what="the client to reconnect")
    pub = _connect(broker, closing)
    # the subscription comes back asynchronously after CONNACK; publish until it is there
    deadline = time.monotonic() + 10
    while not got.got and time.monotonic() < deadline:
        pub.publish("r/1", b"after", qos=1)
        time.sleep(0.05)
    assert got.got and got.got[0] == ("r/1", b"after")
    pub.publish("s", b"stream too", qos=1)
    assert stream.get(timeout=10) == ("s", b"stream too")
    assert sub.stats.connects == 2 and sub.stats.disconnects == 1


def test_unreachable_broker_is_a_clear_error(dead_port) -> None:
    port = dead_port()
    t0 = time.monotonic()
    with pytest.raises(BusError, match=f"cannot reach broker mqtt://127.0.0.1:{port}") as info:
        ferhal.connect(f"mqtt://127.0.0.1:{port}", node="n", timeout=2)
    assert time.monotonic() - t0 < 30
    assert isinstance(info.value, ferhal.FerhalError)


def test_silent_server_times_out_waiting_for_connack() -> None:
    # A TCP listener that never speaks MQTT: connect must give up after its timeout.
    import socket

    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        port = srv.getsockname()[1]
        with pytest.raises(BusError, match="did not answer CONNECT within 0.5 s"):
            ferhal.connect(f"mqtt://127.0.0.1:{port}", timeout=0.5)


def test_closed_bus_refuses_work_and_close_is_idempotent(broker) -> None:
    bus = ferhal.connect(broker.url)
    stream = bus.messages("x")
    with bus:
        assert bus.connected
    assert bus.closed and not bus.connected
    assert stream.closed and list(stream) == []
    bus.close()
    with pytest.raises(BusError, match="closed"):
        bus.publish("x", b"")
    with pytest.raises(BusError, match="closed"):
        bus.subscribe("x", print)


def test_bad_arguments_are_config_errors(broker, closing) -> None:
    bus = _connect(broker, closing)
    with pytest.raises(ferhal.ConfigError, match="wildcard"):
        bus.publish("a/#", b"")
    with pytest.raises(ferhal.ConfigError, match="qos"):
        bus.publish("a", b"", qos=3)
    with pytest.raises(ferhal.ConfigError, match="topic filter"):
        bus.subscribe("a/#/b", print)
    with pytest.raises(ferhal.ConfigError, match="node"):
        ferhal.connect(broker.url, node="Bad Name")
    with pytest.raises(ferhal.ConfigError, match="set_status needs a node"):
        bus.set_status(1, "x")


def test_threads_publish_concurrently(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    got = Collector()
    sub.subscribe("mt/+", got, raw=True)

    def worker(k: int) -> None:
        for i in range(50):
            pub.publish(f"mt/{k}", f"{k}:{i}".encode(), qos=1)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    wait_for(lambda: len(got.got) == 200, what="200 messages from 4 threads")
    for k in range(4):  # per-topic order is kept
        assert [m for t, m in got.got if t == f"mt/{k}"] == [f"{k}:{i}".encode() for i in range(50)]


@pytest.mark.parametrize("qos", [0, 1])
def test_close_right_after_publishing_loses_nothing(broker, closing, wait_for, qos) -> None:
    # paho 2.2 garbles the last packets when DISCONNECT races its writer; close() flushes first.
    sub = _connect(broker, closing)
    stream = sub.messages("burst/#", raw=True)
    for i in range(15):
        with ferhal.connect(broker.url) as pub:
            for k in range(4):
                pub.publish(f"burst/{i}", bytes([k]) * 30, qos=qos)
    wait_for(lambda: stream.received == 60, what="all 60 messages from 15 short-lived publishers")
    assert sub.connected and sub.stats.disconnects == 0


def test_handler_may_subscribe_and_close_the_bus(broker, closing, wait_for) -> None:
    sub = _connect(broker, closing)
    pub = _connect(broker, closing)
    later = Collector()
    subscribed = threading.Event()

    def on_a(topic: str, message: object) -> None:
        sub.subscribe("b", later, raw=True)  # must not wait for SUBACK on the network thread
        subscribed.set()

    sub.subscribe("a", on_a, raw=True)
    sub.subscribe("c", lambda t, m: sub.close(), raw=True)
    pub.publish("a", b"", qos=1)
    wait_for(subscribed.is_set, what="the handler to subscribe")
    deadline = time.monotonic() + 10
    while not later.got and time.monotonic() < deadline:
        pub.publish("b", b"hi", qos=1)
        time.sleep(0.05)
    assert later.got and later.got[0] == ("b", b"hi")
    pub.publish("c", b"", qos=1)
    wait_for(lambda: sub.closed and not sub.connected, what="the handler to close the bus")


def test_qos1_publishes_held_while_down_are_bounded(broker, closing, wait_for) -> None:
    # paho keeps QoS 1/2 publishes made while the connection is down; its queue had no bound
    bus = _connect(broker, closing, max_queued=5)
    broker.kill()
    wait_for(lambda: not bus.connected, what="the client to notice the broker is gone")
    sent = [bus.publish("q/held", f"m{i}".encode(), qos=1) for i in range(8)]
    assert sent == [True] * 5 + [False] * 3
    assert bus.stats.publish_failed == 3 and bus.stats.published == 5
    broker.start()  # same port: the 5 held messages go out after the reconnect
    wait_for(lambda: bus.connected, timeout=15, what="the client to reconnect")
    assert bus.flush(timeout=10)
    assert bus.publish("q/held", b"after", qos=1)  # acknowledged: room again


def test_qos1_publish_while_down_does_not_break_later_publishes_or_close(broker, closing, wait_for) -> None:
    # a QoS 1 publish during an outage left paho's info at NO_CONN: every later QoS 1/2 publish
    # and close() then raised RuntimeError (the manager's thread and ferhal-link died of it)
    bus = _connect(broker, closing)
    broker.kill()
    wait_for(lambda: not bus.connected, what="the client to notice the broker is gone")
    assert bus.publish("q/down", b"first", qos=1)  # held by paho for the reconnect
    assert bus.publish("q/down", b"second", qos=2)
    broker.start()
    wait_for(lambda: bus.connected, timeout=15, what="the client to reconnect")
    assert bus.flush(timeout=10)  # both were sent after the reconnect and acknowledged
    assert bus.publish("q/down", b"third", qos=1)
    bus.close()
    assert bus.stats.publish_failed == 0 and bus.stats.published == 3
