"""The broker's default packet limit carries the largest frame the default pixel budget admits.

docs/PROTOCOL.md §4: a frame may hold a raw 3-bytes-a-pixel image of up to 8,000,000 pixels plus 4 KiB of
map, and the bus client accepts exactly that; a broker refusing it by default would drop a camera's raw
frames (it did: its default limit was 16 MiB).
"""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import ferhal
from ferhal.protocol import Encoding, FrameMessage

#: 2,000 × 4,000 = 8,000,000 pixels: the default budget exactly (docs/PROTOCOL.md §4, DECISIONS "Pixel budget")
W, H = 4000, 2000


def test_a_raw_frame_of_the_whole_default_budget_gets_through(tmp_path: Path, free_port, wait_for) -> None:
    port = free_port()
    log = open(tmp_path / "broker.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "ferhal.broker.cli", "--host=127.0.0.1", f"--port={port}"],
                            stdout=log, stderr=subprocess.STDOUT)
    log.close()
    url = f"mqtt://127.0.0.1:{port}"
    try:
        wait_for(lambda: _up(url), 15, "ferhal-broker to listen")
        got: list[FrameMessage] = []
        done = threading.Event()
        with ferhal.connect(url) as sub, ferhal.connect(url) as pub:
            sub.subscribe("ferhal/frames/big", lambda _t, m: (got.append(m), done.set()))
            data = bytes(range(256)) * (W * H * 3 // 256)
            frame = FrameMessage(width=W, height=H, encoding=Encoding.BGR8, data=data, source="cam", seq=1, stamp=1)
            assert pub.publish("ferhal/frames/big", frame, qos=1)
            assert pub.flush(30), "the broker did not acknowledge the frame"
            assert done.wait(30), (tmp_path / "broker.log").read_text()[-2000:]
        assert (got[0].width, got[0].height, len(got[0].data)) == (4000, 2000, 24_000_000)
        assert got[0].data == data
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _up(url: str) -> bool:
    try:
        ferhal.connect(url, timeout=1).close()
        return True
    except ferhal.bus.BusError:
        return False
