"""The YARP bridge: the bottle of docs/YARP.md ("Bridge") both ways, and yarp-forward on a real broker."""

from __future__ import annotations

import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

import ferhal
from ferhal import Expression
from ferhal.firmware_mocks import yarp_wire
from ferhal.firmware_mocks.yarp_names import YarpNameServer
from ferhal.protocol import ExpressionMessage, now_us
from ferhal.topology.yarp_forward import YarpForward
from ferhal.yarp import BottleError, NameServer, Vocab, connect, register
from ferhal.yarp.bridge import from_bottle, to_bottle

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "icub-yarp-lab.toml"


def test_to_bottle_is_name_confidence_scores() -> None:
    scores = (0.0, 0.75, 0.0, 0.25, 0.0, 0.0, 0.0, 0.0)
    msg = ExpressionMessage(category=Expression.HAPPY, confidence=0.75, scores=scores, source="esr9", seq=1, stamp=1)
    assert to_bottle(msg) == ["hap", 0.75, [0.0, 0.75, 0.0, 0.25, 0.0, 0.0, 0.0, 0.0]]
    bare = ExpressionMessage(category=Expression.CONTEMPT, source="esr9", seq=1, stamp=1)
    assert to_bottle(bare) == ["con", 1.0, [0.0] * 7 + [1.0]]


@pytest.mark.parametrize("name, category", [("neu", "NEUTRAL"), ("sur", "SURPRISE"), ("fea", "FEAR"),
                                            ("dis", "DISGUST"), ("ang", "ANGER"), ("happy", "HAPPY")])
def test_from_bottle_names(name: str, category: str) -> None:
    msg = from_bottle([name, 0.5, [0.125] * 8], "yarp", 7)
    assert msg.category == Expression[category]
    assert (msg.confidence, msg.scores, msg.source, msg.seq) == (0.5, (0.125,) * 8, "yarp", 7)
    assert from_bottle([Vocab(name[:3])], "yarp", 1).category == Expression[category]


@pytest.mark.parametrize("bottle, words", [
    ([], "empty"), ([3], "not a string"), (["xyz", 0.5], "unknown emotion"), (["hap", 1.5], "0..1"),
    (["hap", 0.5, [0.1] * 7], "8 numbers"), (["hap", 0.5, "x"], "8 numbers"), (["hap", float("nan")], "0..1"),
])
def test_from_bottle_errors(bottle: list, words: str) -> None:
    with pytest.raises(BottleError, match=words):
        from_bottle(bottle, "yarp", 1)


class Reader:
    """A YARP input port written with the mocks' own wire code: collects the bottles it is sent."""

    def __init__(self, names: YarpNameServer, name: str) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.bottles: list[list] = []
        register(NameServer("127.0.0.1", names.port), name, "127.0.0.1", self.sock.getsockname()[1])
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        try:
            conn, _ = self.sock.accept()
        except OSError:
            return
        with conn:
            try:
                yarp_wire.recv_exact(conn, 8)
                n = struct.unpack("<i", yarp_wire.recv_exact(conn, 4))[0]
                yarp_wire.recv_exact(conn, n)
                conn.sendall(b"YA\0\0\0\0RP")
                while True:
                    payload = yarp_wire.read_message(conn)
                    self.bottles.append(yarp_wire.unpack(payload[8:]))
                    conn.sendall(yarp_wire.ACK)
            except (yarp_wire.WireError, OSError):
                return

    def close(self) -> None:
        self.sock.close()


def test_yarp_forward_both_ways(broker, names: YarpNameServer, server: str, closing: Callable,
                                wait_for: Callable) -> None:
    reader = closing(Reader(names, "/consumer/in"))
    bus = closing(ferhal.connect(broker.url, node="bridge-test"))
    out = YarpForward(bus, direction="to-yarp", topic="ferhal/expressions/esr9", port="/consumer/in",
                      yarp_server=server).start()
    back = YarpForward(bus, direction="from-yarp", topic="ferhal/expressions/yarp", port="/ferhal/expressions:i",
                       yarp_server=server).start()
    try:
        got: list[ExpressionMessage] = []
        bus.subscribe("ferhal/expressions/yarp", lambda _t, m: got.append(m))
        scores = (0.0, 0.75, 0.0, 0.25, 0.0, 0.0, 0.0, 0.0)
        deadline = time.monotonic() + 20
        seq = 0
        while not reader.bottles and time.monotonic() < deadline:  # the subscription may still be on its way
            bus.publish("ferhal/expressions/esr9", ExpressionMessage(category=Expression.HAPPY, confidence=0.75,
                                                                     scores=scores, source="esr9", seq=seq,
                                                                     stamp=now_us()))
            seq += 1
            time.sleep(0.1)
        assert reader.bottles and reader.bottles[0] == ["hap", 0.75, [0.0, 0.75, 0.0, 0.25, 0.0, 0.0, 0.0, 0.0]]
        with connect("/ferhal/expressions:i", server) as conn:
            conn.write(["sad", 0.5, [0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0]])
            conn.write(["nonsense"])  # dropped, counted; the port keeps working
            conn.write(["ang", 0.25])
        wait_for(lambda: len(got) >= 2, 10, "two messages from the YARP side")
        assert [(m.category, m.confidence, m.source) for m in got[:2]] == \
            [(Expression.SAD, 0.5, "yarp"), (Expression.ANGER, 0.25, "yarp")]
        assert got[0].scores == (0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0)
        assert back.stats["bad"] == 1
    finally:
        out.stop()
        back.stop()


def test_example_topology_plan() -> None:
    proc = subprocess.run([sys.executable, "-m", "ferhal.cli", "run", str(EXAMPLE), "--node", "pc-a", "--dry-run"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "pc-a/yarp-forward#1: ferhal/expressions/esr9 -> YARP /expressionConsumer/in" in proc.stdout
    assert "pc-a/yarp-forward#2: YARP /ferhal/expressions:i -> ferhal/expressions/yarp" in proc.stdout
    assert "--port=/icub/face/emotions/in --yarp-server=127.0.0.1:10000 -- icub-yarp" in proc.stdout
