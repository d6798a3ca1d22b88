"""The replayer on a fake clock: only retained state, a stop mid-wait, progress reports, a file damaged mid-replay."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from ferhal.protocol import ExpressionMessage, State, StatusMessage, encode
from ferhal.record.format import SessionError
from ferhal.record.replay import Replayer
from ferhal.record.writer import SessionWriter

T0 = 1_700_000_000_000_000_000


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.on_sleep = lambda: None

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s
        self.on_sleep()


def _expr(seq: int) -> bytes:
    return encode(ExpressionMessage(source="esr9", seq=seq, stamp=T0 // 1000, category=1))


def _session(path: Path, times: list[float], retained: bool = True, **kw) -> Path:
    w = SessionWriter(path, **kw)
    if retained:
        w.add_received("ferhal/status/fer", encode(StatusMessage(source="fer", state=State.ONLINE)), True, T0)
    for i, t in enumerate(times):
        w.add_received("ferhal/expressions/esr9", _expr(i), False, T0 + int(t * 1e9))
    w.close()
    return path


def test_a_session_of_retained_state_only_sends_it_once_and_ends(tmp_path: Path) -> None:
    path = _session(tmp_path / "s.mcap", [])
    sent: list[tuple[str, bool]] = []
    r = Replayer(str(path), lambda t, d, ret: sent.append((t, ret)))
    assert r.run(threading.Event(), loop=True) == 1  # nothing timed: even loop=True ends at once
    assert sent == [("ferhal/status/fer", True)]


def test_a_stop_while_waiting_for_the_next_message_sends_no_more(tmp_path: Path) -> None:
    path = _session(tmp_path / "s.mcap", [0.0, 1.0, 2.0], retained=False)
    clock, stop = FakeClock(), threading.Event()
    clock.on_sleep = stop.set  # the user presses Ctrl-C while the replayer waits for message 2
    sent: list[str] = []
    r = Replayer(str(path), lambda t, d, ret: sent.append(t), clock=clock, sleep=clock.sleep)
    assert r.run(stop) == 1
    assert sent == ["ferhal/expressions/esr9"]


def test_progress_is_reported_every_interval_and_at_the_end(tmp_path: Path) -> None:
    path = _session(tmp_path / "s.mcap", [0.0, 0.5, 1.0, 2.5, 4.0], retained=False)
    clock = FakeClock()
    reports: list[tuple[float, float, int]] = []
    r = Replayer(str(path), lambda t, d, ret: None, clock=clock, sleep=clock.sleep, rate=2.0)
    r.run(threading.Event(), progress=lambda done, total, n: reports.append((round(done, 6), total, n)),
          progress_every=0.5)
    # at rate 2 the messages go out at 0, 0.25, 0.5, 1.25, 2.0 s of a 2.0 s replay
    assert reports == [(0.5, 2.0, 3), (1.25, 2.0, 4), (2.0, 2.0, 5), (2.0, 2.0, 5)]


def test_a_file_cut_short_during_the_replay_is_an_error_not_a_silent_end(tmp_path: Path) -> None:
    path = _session(tmp_path / "s.mcap", [i * 0.01 for i in range(400)], retained=False,
                    compression="none", chunk_size=256)
    size = path.stat().st_size
    gate = threading.Event()
    sent: list[int] = []

    def publish(topic: str, data: bytes, retain: bool) -> None:
        if not sent:
            os.truncate(path, size // 2)  # the file is cut while the reader is still ahead of us
            gate.wait(0.6)  # and the publisher is slow: the read-ahead queue fills up meanwhile
        sent.append(len(data))

    clock = FakeClock()
    r = Replayer(str(path), publish, clock=clock, sleep=clock.sleep)
    with pytest.raises(SessionError) as info:
        r.run(threading.Event())
    assert str(path) in str(info.value)
    assert 1 <= len(sent) < 400


def test_a_stop_from_the_publisher_ends_the_read_ahead_too(tmp_path: Path) -> None:
    path = _session(tmp_path / "s.mcap", [i * 0.01 for i in range(400)], retained=False,
                    compression="none", chunk_size=256)
    stop = threading.Event()
    sent: list[int] = []

    def publish(topic: str, data: bytes, retain: bool) -> None:
        sent.append(1)
        if len(sent) == 1:
            threading.Event().wait(0.5)  # the read-ahead fills its queue and waits
            stop.set()

    clock = FakeClock()
    before = {t.ident for t in threading.enumerate()}
    r = Replayer(str(path), publish, clock=clock, sleep=clock.sleep)
    assert r.run(stop) == 1
    readers = [t for t in threading.enumerate() if t.name == "ferhal-replay-read" and t.ident not in before]
    for t in readers:
        t.join(5)
    assert not any(t.is_alive() for t in readers)
