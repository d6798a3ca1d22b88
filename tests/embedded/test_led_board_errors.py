"""Every way the LED-board mock refuses a frame or a message, each provoked with literal bytes (CBOR from
RFC 8949, frames per docs/PROTOCOL.md §2) and counted under its fixed reason; good frames still pass after."""

from __future__ import annotations

import pytest

from ferhal.firmware_mocks import led_board
from ferhal.protocol import cobs_encode, crc16, frame_bytes

# {0: 1, 10: 2}: an expression, category Sad (docs/PROTOCOL.md keys 0 kind, 10 category)
SAD = bytes.fromhex("a2 00 01 0a 02")


@pytest.mark.parametrize(
    ("message", "reason"),
    [
        ("80", "not a map"),                                 # []
        ("a1 61 61 01", "map keys must be unsigned integers"),  # {"a": 1}
        ("a2 00 01 00 01", "duplicate key"),                 # {0: 1, 0: 1}
        ("a2 00 01 0a 02 00", "trailing bytes"),
        ("a2 00 01 0a", "truncated"),                        # a value missing
        ("a2 00 01 0a 19 00", "truncated"),                  # a 2-byte argument with one byte
        ("a2 00 01 0a 1c", "unsupported CBOR additional info"),  # additional info 28 is reserved
        ("a3 00 01 0a 02 03 c0 00", "tags are not allowed"),
        ("a3 00 01 0a 02 03 81 81 81 00", "nested too deep"),
        ("a3 00 01 0a 02 03 63 61 62", "truncated"),         # a 3-byte text with 2 bytes
        ("a1 00 09", "kind unknown"),                        # {0: 9}
        ("a1 00 01", "category out of range"),               # an expression without key 10
        ("a2 00 01 0a 08", "category out of range"),         # category 8
        ("a2 00 01 0a 20", "category out of range"),         # category -1 (a negative int)
    ],
)
def test_bad_messages_are_counted_by_reason(message: str, reason: str) -> None:
    board = led_board.LedBoard(name="t")
    assert board.handle(bytes.fromhex(message)) is None
    assert dict(board.errors) == {f"message: {reason}": 1}
    assert board.category is None and board.shown == 0
    # a good message after it is shown, and reported in a status
    assert board.handle(SAD) is not None and board.category == 2 and board.shown == 1
    assert "bad frames 1" in board.detail()


def test_frames_and_statuses_are_not_for_a_led_board() -> None:
    board = led_board.LedBoard(name="t")
    assert board.handle(bytes.fromhex("a1 00 02")) is None  # kind 2, frame
    assert board.handle(bytes.fromhex("a1 00 03")) is None  # kind 3, status
    assert board.bad == 0 and board.shown == 0


def test_the_same_category_twice_sends_no_second_status() -> None:
    board = led_board.LedBoard(name="t")
    assert board.handle(SAD) is not None
    assert board.handle(SAD) is None
    assert board.shown == 2 and board.seq == 1


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        ("09 01 02", "COBS group runs past the frame"),
        ("02 01 00", None),  # a zero inside is a delimiter: two pieces, see below
        ("01", "frame too short"),
        ("03 ff ff", "frame too short"),  # only a CRC (of no bytes: 0xFFFF)
    ],
)
def test_bad_frames_are_counted_by_reason(content: str, reason: str | None) -> None:
    board = led_board.LedBoard(name="t")
    rx = led_board.StreamReceiver(board)
    got = rx.feed(bytes.fromhex(content) + b"\x00" + frame_bytes(SAD))
    assert got == [SAD]
    if reason is not None:
        assert dict(board.errors) == {f"frame: {reason}": 1}


def test_a_bad_crc_is_counted() -> None:
    board = led_board.LedBoard(name="t")
    rx = led_board.StreamReceiver(board)
    good = frame_bytes(SAD)
    # Sad's CRC on a message whose category byte was changed to 3 (Surprise) on the way
    bad = cobs_encode(bytes.fromhex("a2 00 01 0a 03") + crc16(SAD).to_bytes(2, "big")) + b"\x00"
    assert rx.feed(bad + good) == [SAD]
    assert dict(board.errors) == {"frame: CRC mismatch": 1}


def test_an_oversize_frame_is_counted_and_the_next_passes() -> None:
    board = led_board.LedBoard(name="t")
    rx = led_board.StreamReceiver(board)
    assert rx.feed(b"\x01" * 5000) == []
    assert rx.feed(b"\x01" * 5000 + b"\x00" + frame_bytes(SAD)) == [SAD]
    assert dict(board.errors) == {"frame: oversize": 1}


def test_the_boards_own_frames_match_the_spec_example() -> None:
    # docs/PROTOCOL.md §2's example frame, unframed by the board's own code
    spec_frame = bytes.fromhex(
        "02 a6 06 01 01 07 02 1b 07 06 0a 24 18 1e 40 0c 03 64 65 73 72 39 0a 01 0b f9 3b 03 66 ee")
    message = led_board.from_frame(spec_frame)
    assert message.hex(" ") == "a6 00 01 01 07 02 1b 00 06 0a 24 18 1e 40 00 03 64 65 73 72 39 0a 01 0b f9 3b 00"
    assert led_board.to_frame(message) == spec_frame + b"\x00"
    assert led_board.read_uint_fields(message)[10] == 1  # category Happy


def test_the_mock_command_line_refuses_bad_options_and_a_missing_can_channel() -> None:
    import subprocess
    import sys

    def mock(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "ferhal.firmware_mocks.cli", "led-board", *args],
                              capture_output=True, text=True, timeout=60)

    r = mock("--name", "Bad Name")
    assert r.returncode == 2
    assert r.stderr.strip() == "ferhal-mock led-board: --name 'Bad Name': must be 1..32 of [a-z0-9_.-]"
    r = mock("--can-channel", "nosuchcan0", "--can-interface", "socketcan")
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    # no such interface, or no CAN in this kernel at all: either way the channel is named
    assert lines[0].startswith("ferhal-mock led-board: cannot start on CAN socketcan:nosuchcan0: "), r.stderr
    assert r.stdout == ""  # no device path printed: nothing started
