"""Replaying is for feeding a session to other nodes: frames into ``ferhal-fer``; and the recorder's drop count."""

from __future__ import annotations

import subprocess
import sys
import threading
from collections import Counter
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pytest

import ferhal
from ferhal import Expression
from ferhal.bus.url import parse_url
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, State, decode, encode
from ferhal.record.reader import read_session
from ferhal.record.recorder import Recorder, status_line
from ferhal.record.writer import SessionWriter

FER = str(Path(sys.executable).with_name("ferhal-fer"))
T0 = 1_700_000_000_000_000_000


def _astronaut_jpeg() -> bytes:
    raw = resources.files("ferhal").joinpath("data/faces/astronaut.png").read_bytes()
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
    ok, jpg = cv2.imencode(".jpg", cv2.resize(img, (320, 240)))
    assert ok
    return jpg.tobytes()


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_replayed_frames_drive_ferhal_fer(broker, collector, run_ferhal, tmp_path: Path, wait_for) -> None:
    session = tmp_path / "frames.mcap"
    w = SessionWriter(session)
    jpg = _astronaut_jpeg()
    stamps = {}
    for i in range(12):  # 12 frames at 5 fps: the smiling astronaut (NASA, public domain)
        stamps[i] = T0 // 1000 + i * 200_000
        w.add_received("ferhal/frames/esr9", encode(FrameMessage(source="cam", seq=i, stamp=stamps[i], width=320,
                                                                 height=240, encoding=Encoding.JPEG, data=jpg)),
                       False, T0 + i * 200_000_000)
    w.close()
    out = collector(broker.url, "ferhal/#")
    log = open(tmp_path / "fer.log", "wb")
    fer = subprocess.Popen([FER, "--broker", broker.url, "--output", "ferhal/expressions/replayed"], stdout=log,
                           stderr=subprocess.STDOUT)
    log.close()
    try:
        def online() -> bool:
            got = [decode(d) for t, d, *_ in out.items() if t == "ferhal/status/fer"]
            return bool(got) and got[-1].state == State.ONLINE

        wait_for(online, 60, "ferhal-fer online")
        r = run_ferhal("replay", str(session), "--broker", broker.url, "-q")
        assert r.returncode == 0, r.stderr

        def expressions() -> list[ExpressionMessage]:
            return [decode(d) for t, d, *_ in out.items() if t == "ferhal/expressions/replayed"]

        wait_for(lambda: any(e.raw == Expression.HAPPY for e in expressions()), 30, "a happy expression")
        for e in expressions():  # each names the recorded frame it came from, with that frame's own stamp
            assert e.frame in stamps and e.stamp == stamps[e.frame]
    finally:
        fer.terminate()
        fer.wait(15)
        print((tmp_path / "fer.log").read_text()[-2000:])


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_drops_are_counted_said_and_kept_in_the_file(broker, tmp_path: Path, wait_for) -> None:
    path = tmp_path / "d.mcap"
    writer = SessionWriter(path)
    rec = Recorder(parse_url(broker.url), ["ferhal/#"], writer, max_queued=5)
    rec.connect()
    with ferhal.connect(broker.url) as bus:  # 20 messages while nobody drains the queue of 5
        for i in range(20):
            bus.publish("ferhal/expressions/esr9", ExpressionMessage(source="esr9", seq=i, category=1))
        assert bus.flush(10)
    wait_for(lambda: rec.counts.received["ferhal/expressions/esr9"] == 20, 10, "all 20 at the recorder")
    assert "15 DROPPED" in status_line(rec.counts, writer, 1.0, Counter(), 1.0)
    stop = threading.Event()
    stop.set()
    rec.run(stop)  # drains the 5 it kept, disconnects, closes the file
    session, entries = read_session(path)
    assert [decode(e.data).seq for e in entries] == [0, 1, 2, 3, 4]
    assert session.metadata["ferhal.recorder"] == {"dropped": "15", "dropped:ferhal/expressions/esr9": "15"}
