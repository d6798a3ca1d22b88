"""The LED-board mock, driven by ferhal's own codec over a pty and over the virtual CAN bus."""

from __future__ import annotations

import subprocess
import sys
import time
import uuid

import pytest
import serial

from ferhal import Expression
from ferhal.protocol import Deframer, Encoding, ExpressionMessage, FrameMessage, State, StatusMessage, frame
from ferhal.protocol.can import CanConfig, CanLink


class PtyHost:
    """The host end of the board's pty: ferhal's Deframer collects the board's status messages."""

    def __init__(self, path: str) -> None:
        self.port = serial.serial_for_url(path, baudrate=115200, timeout=0.1)
        self.deframer = Deframer()
        self.statuses: list[StatusMessage] = []

    def send(self, data: bytes) -> None:
        self.port.write(data)
        self.port.flush()

    def wait_status(self, pred, timeout: float = 10.0) -> StatusMessage:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.deframer.feed(self.port.read(4096)):
                assert isinstance(m, StatusMessage), m
                self.statuses.append(m)
            for m in self.statuses:
                if pred(m):
                    return m
        raise AssertionError(f"no matching status; got {[m.detail for m in self.statuses]}")


def expr(category: Expression, seq: int = 0) -> ExpressionMessage:
    return ExpressionMessage(category=category, source="esr9", seq=seq, stamp=1)


def test_pty_board_shows_colours_and_counts_bad_frames(boards) -> None:
    proc, path = boards.start("--name", "board1", "--heartbeat", "0.2")
    try:
        host = PtyHost(path)
        first = host.wait_status(lambda m: True)
        assert first.source == "board1" and first.state is State.ONLINE
        assert first.detail.startswith("showing off #000000")
        host.send(frame(expr(Expression.HAPPY)))
        st = host.wait_status(lambda m: "showing happy #ffd700" in (m.detail or ""))
        assert "bad frames 0" in st.detail
        bad = bytearray(frame(expr(Expression.ANGER)))
        bad[3] ^= 0x40  # corrupt: CRC fails
        host.send(bytes(bad) + b"\x05garbage\x00")
        # a frame message is not for this board: ignored, not counted
        host.send(frame(FrameMessage(width=1, height=1, encoding=Encoding.MONO8, data=b"\x01", source="c")))
        host.send(frame(expr(Expression.SAD, 1)))
        st = host.wait_status(lambda m: "showing sad #1e90ff" in (m.detail or ""))
        assert "bad frames 2" in st.detail and "shown 2" in st.detail
        seqs = [m.seq for m in host.statuses]
        assert seqs == sorted(seqs)
        host.port.close()
    finally:
        assert boards.stop(proc) == 0


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
def test_can_board_classic_and_fd(fd: bool) -> None:
    """python-can's virtual bus lives inside one process, so the board runs here, in a thread."""
    import threading

    from ferhal.firmware_mocks import led_board

    channel = f"led-{uuid.uuid4().hex[:8]}"
    host = CanLink(CanConfig(rx_id=0x7E8, tx_id=0x7E0, fd=fd), channel=channel)
    transport = led_board.CanTransport("virtual", channel, 0x7E0, 0x7E8, False, fd)
    board = led_board.LedBoard(name="canboard")
    stop = threading.Event()
    thread = threading.Thread(target=led_board.run, args=(board, transport, stop, 0.2), daemon=True)
    thread.start()

    def wait_for(text: str) -> StatusMessage:
        deadline = time.monotonic() + 10
        seen = []
        while time.monotonic() < deadline:
            m = host.recv(timeout=0.5)
            if m is not None:
                seen.append(m.detail)
                if text in (m.detail or ""):
                    assert isinstance(m, StatusMessage) and m.source == "canboard"
                    return m
        raise AssertionError(f"no status with {text!r} over CAN (fd={fd}): {seen}")

    try:
        wait_for("showing off")
        host.send(expr(Expression.ANGER))
        wait_for("showing anger #ff0000")
        host.send_bytes(b"\xa1\x00\x07")  # a map with key 0 = 7: unknown kind, counted
        host.send(expr(Expression.CONTEMPT))
        assert "bad frames 1" in wait_for("showing contempt").detail
        assert board.errors and board.bad == 1
    finally:
        stop.set()
        thread.join(timeout=10)
        transport.close()
        host.close()
    assert not thread.is_alive()


def test_board_refuses_a_bad_name() -> None:
    proc = subprocess.run([sys.executable, "-m", "ferhal.firmware_mocks.cli", "led-board", "--name", "Bad Name"],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "--name" in proc.stderr


def test_board_code_is_independent_of_the_codec() -> None:
    """The board imports nothing of ferhal (its wire code is its own), so the tests above can fail."""
    import ast

    import ferhal.firmware_mocks.led_board as board

    tree = ast.parse(open(board.__file__, encoding="utf-8").read())
    imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    imported += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert imported and not [m for m in imported if m.startswith("ferhal") or m.startswith(".")]


def test_board_error_counters_stay_bounded_whatever_the_values() -> None:
    from ferhal.firmware_mocks import led_board

    # the counters were keyed by the exception text, which holds the unknown kind / category value
    board = led_board.LedBoard(name="flooded")
    receiver = led_board.StreamReceiver(board)
    for v in range(8, 208):
        assert board.handle(bytes([0xA1, 0x00, 0x18, v])) is None  # {0: v}: an unknown kind
        assert board.handle(bytes([0xA2, 0x00, 0x01, 0x0A, 0x18, v])) is None  # category v
        assert receiver.feed(bytes([v, 1, 1, 0])) == []  # a COBS group that runs past its frame
    assert board.bad == 600
    assert dict(board.errors) == {
        "message: kind unknown": 200, "message: category out of range": 200,
        "frame: COBS group runs past the frame": 200,
    }
