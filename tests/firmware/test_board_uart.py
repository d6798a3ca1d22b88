"""The LED board on its serial line, firmware in QEMU and Python mock alike: boot status, the
colour per category, fault status and counters on bad frames, and no hang or reset under garbage."""

from __future__ import annotations

import random
import time

import pytest

from ferhal.protocol import ExpressionMessage, State, frame, frame_bytes

#: firmware_mocks/led_board.toml: category (docs/PROTOCOL.md code) -> name and colour
COLOURS = {
    0: ("neutral", "#ffffff"), 1: ("happy", "#ffd700"), 2: ("sad", "#1e90ff"), 3: ("surprise", "#ff8c00"),
    4: ("fear", "#8a2be2"), 5: ("disgust", "#32cd32"), 6: ("anger", "#ff0000"), 7: ("contempt", "#8b4513"),
}
TEST_HEARTBEAT_MS = 1000  # the test image's (tests/firmware/conftest.py) and the mock's --heartbeat


def test_boot_status_says_online_and_off(board, uart_of) -> None:
    uart = uart_of(board)
    first = uart.statuses[0]
    assert first.state is State.ONLINE and first.source == "ledboard"
    c = uart.counters(first)
    assert (c.what, c.colour, c.shown, c.bad) == ("off", "#000000", 0, 0)


def test_each_category_shows_its_colour(board, uart_of) -> None:
    uart = uart_of(board)
    for shown, category in enumerate([*range(8), 0], start=1):
        uart.write(uart.expression(category))
        name, colour = COLOURS[category]
        st = uart.wait_status(lambda s, n=name, c=colour: f"showing {n} {c};" in (s.detail or ""),
                              after=len(uart.statuses) - 1 if shown > 1 else 1, what=name)
        assert st.state is State.ONLINE
        assert uart.counters(st).shown == shown and uart.counters(st).bad == 0


def test_same_category_twice_sends_one_status_and_counts_both(board, uart_of) -> None:
    uart = uart_of(board)
    uart.write(uart.expression(2) + uart.expression(2))
    uart.category = 2
    _, c = uart.probe()
    assert c.shown == 3
    assert sum("showing sad" in (s.detail or "") for s in uart.statuses if s.seq < 10) == 1


def test_heartbeat_repeats_the_status(board, uart_of) -> None:
    uart = uart_of(board)
    uart.probe()
    mark = len(uart.statuses)
    t0 = time.monotonic()
    uart.wait_status(lambda s: True, after=mark, timeout=5 * TEST_HEARTBEAT_MS / 1000, what="a heartbeat")
    uart.wait_status(lambda s: True, after=mark + 1, timeout=5 * TEST_HEARTBEAT_MS / 1000, what="a second heartbeat")
    assert time.monotonic() - t0 >= 0.5 * TEST_HEARTBEAT_MS / 1000  # beats, not a burst
    assert [s.seq for s in uart.statuses] == sorted(s.seq for s in uart.statuses)


def _good_body() -> bytes:
    return frame(ExpressionMessage(seq=1, stamp=2, source="host", category=5))[:-1]


# (what is sent, bad frames it adds): docs/PROTOCOL.md §2 -- a bad frame is dropped, counted, and the
# receiver resynchronises at the next 0x00; bytes 0x00 between frames are idle fill.
BAD_INPUT = {
    "garbage": (bytes(range(1, 200)) * 3 + b"\x00", 1),
    "bad-crc": (_good_body()[:-1] + bytes([_good_body()[-1] ^ 0x55]) + b"\x00", 1),
    "truncated": (_good_body()[:8] + b"\x00", 1),
    "short": (b"\x02\x01\x00", 1),
    "oversized": (b"\xff" + b"\x01" * 9000 + b"\x00", 1),
    "not-cbor": (frame_bytes(b"\x82\x01\x02"), 1),
    "zeros": (b"\x00" * 4096, 0),
}


@pytest.mark.parametrize("name", BAD_INPUT)
def test_bad_input_is_counted_reported_as_fault_and_the_next_frame_works(board, uart_of, name: str) -> None:
    uart = uart_of(board)
    _, before = uart.probe()
    data, bad = BAD_INPUT[name]
    mark = len(uart.statuses)
    uart.write(data)
    _, after = uart.probe()
    assert after.bad == before.bad + bad
    assert after.shown == before.shown + 1
    faults = [s for s in uart.statuses[mark:] if s.state is State.FAULT]
    if bad:  # the first bad frame of a run turns the board to fault at once, with the counter
        assert faults and uart.counters(faults[0]).bad == before.bad + 1
    else:
        assert faults == []
    assert uart.statuses[-1].state is State.ONLINE  # a good expression clears the fault


def test_a_random_stream_neither_hangs_nor_resets_the_board(board, uart_of) -> None:
    """Bounded: at most 3 s and 128 KiB of random bytes, then a good frame must still work (the emulated board
    took ~15 KiB/s of garbage on a loaded two-core machine: 512 KiB had not drained within 20 s in one CI run)."""
    uart = uart_of(board)
    st0, before = uart.probe()
    rnd = random.Random(17)
    sent, deadline = 0, time.monotonic() + 3.0
    while sent < 128 * 1024 and time.monotonic() < deadline:
        chunk = rnd.randbytes(4096)
        uart.write(chunk)
        sent += len(chunk)
        uart.poll(0)  # keep reading, so the board's replies never back up
    uart.write(b"\x00")  # the stream stopped mid-frame: end it, as a sender starting again does
    st, after = uart.probe(timeout=60)
    assert sent >= 16 * 1024
    assert after.bad > before.bad  # it saw the garbage as bad frames ...
    assert after.shown >= before.shown + 1  # ... and did not start again from zero
    assert st.seq > st0.seq  # a reset would have restarted the status sequence
    assert not any(uart.counters(s).what == "off" for s in uart.statuses[1:])  # no second boot status
