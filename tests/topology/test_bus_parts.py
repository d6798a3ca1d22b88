"""Forwards, mirrored methods and the expression manager on a real broker."""

from __future__ import annotations

import threading

import cv2
import numpy as np

import ferhal
from ferhal import Expression
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage
from ferhal.topology.forward import Forward, RateLimit, transform_frame
from ferhal.topology.manager import ExpressionManager
from ferhal.topology.mirror import Mirror, mirrored


def _jpeg(w: int, h: int, seq: int = 0) -> FrameMessage:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (0, 0, 255)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return FrameMessage(width=w, height=h, encoding=Encoding.JPEG, data=buf.tobytes(), source="cam", seq=seq,
                        stamp=123)


def test_transform_frame_resizes_and_reencodes() -> None:
    src = _jpeg(640, 480, seq=5)
    out = transform_frame(src, (320, 240), Encoding.BGR8)
    assert (out.width, out.height, out.encoding, out.seq, out.stamp) == (320, 240, Encoding.BGR8, 5, 123)
    px = np.frombuffer(out.data, np.uint8).reshape(240, 320, 3)
    assert px[120, 10, 2] > 200 and px[120, 310, 2] < 50  # left half red, right half black
    assert transform_frame(src, None, None) is src
    back = transform_frame(out, None, Encoding.JPEG, quality=50)
    assert back.encoding is Encoding.JPEG and back.data[:2] == b"\xff\xd8"


def test_rate_limit() -> None:
    r = RateLimit(10)
    assert [r.allow(t) for t in (0.0, 0.05, 0.1, 0.15, 0.2, 1.0)] == [True, False, True, False, True, True]
    assert all(RateLimit(0).allow(0.0) for _ in range(5))


def test_forward_pass_through_and_transform(broker, closing, wait_for) -> None:
    bus = closing(ferhal.connect(broker.url, node="fwd-test"))
    got_raw, got_small = [], []
    bus.subscribe("out/raw", lambda t, m: got_raw.append(m))
    bus.subscribe("out/small", lambda t, m: got_small.append(m))
    f1 = Forward(bus, "in/+", ["out/raw"]).start()
    f2 = Forward(bus, "in/cam", ["out/small"], resize=(64, 48), encoding="jpeg").start()
    try:
        expr = ExpressionMessage(category=Expression.SAD, source="x", stamp=1)
        bus.publish("in/expr", expr)
        bus.publish("in/cam", _jpeg(320, 240, seq=9))
        wait_for(lambda: len(got_raw) == 2 and got_small, what="forwarded messages")
        assert got_raw[0] == expr
        assert (got_small[0].width, got_small[0].height, got_small[0].seq) == (64, 48, 9)
    finally:
        f1.stop()
        f2.stop()


class Greeter:
    def __init__(self, bus, role: str) -> None:
        self.mirror = Mirror(bus, role, namespace="test/mirror")
        self.calls = 0

    @mirrored(publisher="pc-a", timeout=10.0)
    def greet(self, category: Expression) -> ExpressionMessage:
        self.calls += 1
        return ExpressionMessage(category=category, source="pc-a", stamp=7)


def test_mirrored_method_computed_once_received_elsewhere(broker, closing) -> None:
    a = Greeter(closing(ferhal.connect(broker.url, node="pc-a")), "pc-a")
    b = Greeter(closing(ferhal.connect(broker.url, node="pc-icub")), "pc-icub")
    b.mirror.listen("greet")
    result = {}
    t = threading.Thread(target=lambda: result.setdefault("b", b.greet(Expression.NEUTRAL)))
    t.start()
    assert a.greet(Expression.ANGER).category is Expression.ANGER
    t.join(timeout=10)
    assert result["b"].category is Expression.ANGER  # the publisher's result, not its own argument
    assert (a.calls, b.calls) == (1, 0)
    assert b.greet(timeout=0.2) is None  # nothing more was published
    a.mirror.close()
    b.mirror.close()


def test_manager_smooths_and_mirrors(broker, closing, wait_for) -> None:
    bus_a = closing(ferhal.connect(broker.url, node="pc-a"))
    bus_i = closing(ferhal.connect(broker.url, node="pc-icub"))
    watch = closing(ferhal.connect(broker.url))
    seen: list[ExpressionMessage] = []
    watch.subscribe("ferhal/expressions/icub", lambda t, m: seen.append(m))
    stop = threading.Event()
    pub = ExpressionManager(bus_a, "pc-a", outputs=[], publisher="pc-a", namespace="test/m")
    sub = ExpressionManager(bus_i, "pc-icub", outputs=["ferhal/expressions/icub"], publisher="pc-a",
                            namespace="test/m")
    sub.mirror.listen("decide")
    threads = [threading.Thread(target=m.run, args=(stop,)) for m in (pub, sub)]
    for t in threads:
        t.start()
    try:
        assert pub.ready.wait(10) and sub.ready.wait(10)
        seq = [1, 1, 1, 0, 1, 1, 2, 2, 2, 2, 2, 2]
        for i, c in enumerate(seq):
            bus_a.publish("ferhal/expressions/esr9",
                          ExpressionMessage(category=Expression(c), source="esr9", seq=i, stamp=1000 + i, frame=i))
        # window 6, min count 3: N N (fallback) ... H from the 3rd, then stays H, S from the 6th 2
        wait_for(lambda: len(seen) >= 3, what="three decisions")
        assert [m.category for m in seen] == [Expression.NEUTRAL, Expression.HAPPY, Expression.SAD]
        assert seen[1].stamp == 1002 and seen[1].frame == 2 and seen[1].source == "pc-a"
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=5)


def test_manager_repeats_its_decision_for_a_receiver_the_retained_one_missed(broker, closing, wait_for) -> None:
    """RabbitMQ keeps a retained message on the node that received it: a receiver on another node gets none.

    Emulated here by clearing the retained decision before the receiver starts; the publisher's
    repetition (``repeat``) brings the receiver the current decision, emitted once however often repeated.
    """
    bus_a = closing(ferhal.connect(broker.url, node="pc-a"))
    seen: list[ExpressionMessage] = []
    watch = closing(ferhal.connect(broker.url))
    watch.subscribe("ferhal/expressions/icub", lambda t, m: seen.append(m))
    stop = threading.Event()
    pub = ExpressionManager(bus_a, "pc-a", outputs=[], publisher="pc-a", namespace="test/r", repeat=0.2)
    threads = [threading.Thread(target=pub.run, args=(stop,))]
    threads[0].start()
    try:
        assert pub.ready.wait(10)
        for i in range(3):  # neutral (the fallback, 1 of 3), then happy from the third
            bus_a.publish("ferhal/expressions/esr9", ExpressionMessage(category=Expression.HAPPY, source="esr9",
                                                                     seq=i, stamp=2000 + i))
        wait_for(lambda: pub.stats["emitted"] == 2, what="the publisher's two decisions")
        bus_a.publish("test/r/decide", b"", qos=1, retain=True)  # no retained decision for late receivers
        assert bus_a.flush(5)
        bus_i = closing(ferhal.connect(broker.url, node="pc-icub"))
        sub = ExpressionManager(bus_i, "pc-icub", outputs=["ferhal/expressions/icub"], publisher="pc-a",
                                namespace="test/r", repeat=0.2)
        threads.append(threading.Thread(target=sub.run, args=(stop,)))
        threads[1].start()
        wait_for(lambda: len(seen) >= 1, what="the late receiver to emit the current decision")
        assert seen[0].category == Expression.HAPPY and seen[0].stamp == 2002 and seen[0].source == "pc-a"
        wait_for(lambda: sub.stats["repeats_seen"] >= 3, what="three more repetitions at the receiver")
        assert len(seen) == 1 and sub.stats["emitted"] == 1  # repetitions are not emitted again
        assert pub.stats["repeated"] >= 3 and pub.stats["emitted"] == 2
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=5)


def test_manager_repeat_must_be_finite_and_not_negative() -> None:
    import pytest

    from ferhal.errors import ConfigError

    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ConfigError, match="repeat"):
            ExpressionManager(object(), "pc-a", repeat=bad)


def test_transform_frame_raw_inputs_and_refused_targets() -> None:
    import pytest

    from ferhal.protocol import ProtocolError

    rgb = FrameMessage(width=4, height=2, encoding=Encoding.RGB8, data=bytes([255, 0, 0] * 8), source="cam", stamp=1)
    out = transform_frame(rgb, (2, 1), None)
    assert (out.encoding, out.width, out.height) == (Encoding.BGR8, 2, 1)
    assert out.data[:3] == bytes([0, 0, 255])  # red, now in BGR order
    mono = FrameMessage(width=2, height=2, encoding=Encoding.MONO8, data=bytes([9, 9, 9, 9]), source="cam", stamp=1)
    assert transform_frame(mono, None, Encoding.PNG).data[:4] == b"\x89PNG"
    with pytest.raises(ProtocolError, match="re-encodes frames as jpeg, png, bgr8"):
        transform_frame(mono, (1, 1), Encoding.MONO8)
    bad = FrameMessage(width=2, height=2, encoding=Encoding.JPEG, data=b"not a jpeg", source="cam", stamp=1)
    with pytest.raises(ProtocolError, match="do not decode as jpeg"):
        transform_frame(bad, (1, 1), None)
