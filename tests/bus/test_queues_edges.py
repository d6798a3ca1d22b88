"""The consumer queues at their edges: a FIFO that must hold something, nothing accepted after close, close
once only, a consumer waiting without a timeout woken by an item or by close, and Latest's iteration."""

from __future__ import annotations

import threading
import time

import pytest

from ferhal.bus.queues import Latest, MessageStream


def test_a_stream_must_hold_at_least_one_item() -> None:
    with pytest.raises(ValueError, match="maxsize 0 must be at least 1"):
        MessageStream(maxsize=0)


def test_nothing_is_taken_after_close_and_close_unsubscribes_once() -> None:
    calls: list[str] = []
    for sink in (MessageStream(maxsize=3), Latest()):
        sink._on_close = lambda: calls.append("unsubscribe")
        sink.put(("a", 1))
        sink.close()
        sink.close()
        sink.put(("b", 2))
        assert sink.closed and sink.received == 1 and sink.dropped == 0
        assert sink.get(0.01) == ("a", 1)  # what came before close is still taken
        assert sink.get(0.01) is None
    assert calls == ["unsubscribe", "unsubscribe"]  # once per sink


def test_a_consumer_waiting_without_timeout_gets_the_item_put_later() -> None:
    for sink in (MessageStream(), Latest()):
        got: list[object] = []
        t = threading.Thread(target=lambda s=sink, g=got: g.append(s.get()), daemon=True)
        t.start()
        time.sleep(0.1)
        sink.put(("ferhal/x", 42))
        t.join(10)
        assert not t.is_alive() and got == [("ferhal/x", 42)]


def test_close_wakes_a_consumer_waiting_without_timeout() -> None:
    s = MessageStream()
    got: list[object] = ["nothing yet"]
    t = threading.Thread(target=lambda: got.__setitem__(0, s.get()), daemon=True)
    t.start()
    time.sleep(0.1)
    assert t.is_alive()  # positive control: it really waits
    s.close()
    t.join(10)
    assert not t.is_alive() and got == [None]


def test_latest_iterates_the_newest_items_until_closed() -> None:
    latest = Latest()
    latest.put(("t", 1))
    latest.put(("t", 2))  # replaces 1, which is counted as dropped
    seen: list[object] = []

    def consume() -> None:
        for item in latest:
            seen.append(item)
            if item == ("t", 2):
                latest.put(("t", 3))
            if item == ("t", 3):
                latest.close()

    t = threading.Thread(target=consume, daemon=True)
    t.start()
    t.join(20)
    assert not t.is_alive()
    assert seen == [("t", 2), ("t", 3)] and latest.dropped == 1 and latest.received == 3
