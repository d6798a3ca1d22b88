"""The replayer's schedule on a fake clock: original spacing, rate, retained first, filters, remap, window, restamp."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from ferhal.errors import ConfigError
from ferhal.protocol import ExpressionMessage, State, StatusMessage, decode, encode
from ferhal.record.replay import Replayer, parse_remap, remap_topic
from ferhal.record.writer import SessionWriter

T0 = 1_700_000_000_000_000_000


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        assert s > 0
        self.now += s


def expr(seq: int, stamp_us: int, cat: int = 1) -> bytes:
    return encode(ExpressionMessage(source="esr9", seq=seq, stamp=stamp_us, category=cat))


@pytest.fixture
def session(tmp_path: Path) -> Path:
    """Retained status at 0 s; expressions at 0.5, 1.0, 2.5, 4.0 s; a frame topic at 1.5 s; a $SYS message."""
    f = tmp_path / "s.mcap"
    w = SessionWriter(f)
    w.add_received("ferhal/status/fer", encode(StatusMessage(source="fer", state=State.ONLINE)), True, T0)
    for i, t in enumerate((0.5, 1.0, 2.5, 4.0)):
        w.add_received("ferhal/expressions/esr9", expr(i, (T0 + int(t * 1e9)) // 1000 - 30_000), False,
                       T0 + int(t * 1e9))
        if i == 1:
            w.add_received("ferhal/frames/cam", b"\xa0", False, T0 + int(1.5e9))
            w.add_received("$SYS/broker/load", b"1", False, T0 + int(1.6e9))
        if i == 2:
            w.add_received("ferhal/status/fer", encode(StatusMessage(source="fer", state=State.FAULT)), False,
                           T0 + int(3e9))
    w.close()
    return f


def replay(path: Path, **kw) -> tuple[list[tuple[float, str, bytes, bool]], Replayer]:
    clock = FakeClock()
    sent: list[tuple[float, str, bytes, bool]] = []
    r = Replayer(str(path), lambda t, d, ret: sent.append((round(clock.now - 100.0, 6), t, d, ret)), clock=clock,
                 sleep=clock.sleep, **kw)
    r.run(threading.Event())
    return sent, r


def test_original_spacing_retained_first(session: Path) -> None:
    sent, r = replay(session)
    assert [(t, topic, ret) for t, topic, _d, ret in sent] == [
        (0.0, "ferhal/status/fer", True),  # retained state, before the timed part
        (0.0, "ferhal/expressions/esr9", False),
        (0.5, "ferhal/expressions/esr9", False),
        (1.0, "ferhal/frames/cam", False),  # the $SYS message is never republished
        (2.0, "ferhal/expressions/esr9", False),
        (2.5, "ferhal/status/fer", True),  # status topics are retained by protocol: republished retained
        (3.5, "ferhal/expressions/esr9", False),
    ]
    assert decode(sent[1][2]) == ExpressionMessage(source="esr9", seq=0, stamp=(T0 + 500_000_000) // 1000 - 30_000,
                                                   category=1)
    assert max(abs(e) for e in r.errors) < 1e-9


def test_rate_scales_the_schedule(session: Path) -> None:
    sent, _ = replay(session, rate=2.0)
    assert [t for t, *_ in sent] == [0.0, 0.0, 0.25, 0.5, 1.0, 1.25, 1.75]


def test_topics_remap_and_window(session: Path) -> None:
    sent, _ = replay(session, topics=["ferhal/expressions/#"], remap=parse_remap(["ferhal/expressions=lab/expr"]),
                     start=0.9, end=3.0)
    assert [(t, topic) for t, topic, *_ in sent] == [(0.0, "lab/expr/esr9"), (1.5, "lab/expr/esr9")]


def test_restamp_keeps_each_message_age(session: Path) -> None:
    import time

    before = time.time_ns() // 1000
    sent, _ = replay(session, restamp=True, topics=["ferhal/expressions/esr9"])
    stamps = [decode(d).stamp for _t, _topic, d, _r in sent]
    # each message is 30 ms older than its receive time, on the replay's clock; spacing kept
    assert before - 30_000 - 5_000_000 < stamps[0] < time.time_ns() // 1000
    assert [s - stamps[0] for s in stamps] == [0, 500_000, 2_000_000, 3_500_000]


def test_bad_options() -> None:
    with pytest.raises(ConfigError, match="FROM=TO"):
        parse_remap(["nothing"])
    with pytest.raises(ConfigError, match="FROM=TO"):
        parse_remap(["a/#=b"])
    assert remap_topic("ferhal/frames/cam", [("ferhal/frames/cam", "x")]) == "x"
    assert remap_topic("ferhal/framesX/cam", [("ferhal/frames", "x")]) == "ferhal/framesX/cam"
    with pytest.raises(ConfigError, match="positive"):
        Replayer("f", lambda *a: None, rate=0)
    with pytest.raises(ConfigError, match="after"):
        Replayer("f", lambda *a: None, start=3, end=2)


def test_loop_starts_again_until_stopped(session: Path) -> None:
    clock = FakeClock()
    stop = threading.Event()
    sent: list[tuple[float, str]] = []

    def publish(topic: str, data: bytes, retain: bool) -> None:
        sent.append((round(clock.now - 100.0, 6), topic))
        if len(sent) == 13:
            stop.set()

    Replayer(str(session), publish, clock=clock, sleep=clock.sleep, topics=["ferhal/expressions/#"]).run(
        stop, loop=True)
    # four expressions per pass (0, 0.5, 2.0, 3.5 s after the pass starts), the retained status not included
    assert [t for _, t in sent] == ["ferhal/expressions/esr9"] * 13
    assert [t for t, _ in sent[:9]] == [0.0, 0.5, 2.0, 3.5, 3.5, 4.0, 5.5, 7.0, 7.0]
