"""Framing at its edges (docs/PROTOCOL.md §2), with literal bytes as oracles.

A message of exactly ``max_message_size`` bytes passes whatever its COBS overhead, one byte more is an
oversize frame; a frame that holds only a CRC is "short"; the check on the decoded message length is
the one that catches a zero-heavy message (COBS grows it by one byte only) that still fits the frame
bound.
"""

from __future__ import annotations

import pytest

from ferhal import Expression
from ferhal.protocol import Deframer, FramingError, StatusMessage, frame, frame_bytes, unframe

# docs/PROTOCOL.md §1-§2: the example expression, its 27 message bytes and its frame
SPEC_MESSAGE = bytes.fromhex("a6 00 01 01 07 02 1b 00 06 0a 24 18 1e 40 00 03 64 65 73 72 39 0a 01 0b f9 3b 00")
SPEC_FRAME = bytes.fromhex(
    "02 a6 06 01 01 07 02 1b 07 06 0a 24 18 1e 40 0c 03 64 65 73 72 39 0a 01 0b f9 3b 03 66 ee 00"
)
# a good frame that must still come through after each bad one (a positive control)
AFTER = StatusMessage(state=1, stamp=5)


def _no_zero_body(n: int) -> bytes:
    """``n`` message bytes without a 0x00 whose CRC has no 0x00 either: COBS's worst-case overhead."""
    for salt in range(1, 256):
        body = bytes(((i * 7 + salt) % 255) + 1 for i in range(n))
        f = frame_bytes(body)
        if f.count(0) == 1:  # only the delimiter: neither the body nor the CRC held a zero
            return body
    raise AssertionError("no zero-free body found")  # pragma: no cover


def test_spec_frame_unframes_to_the_spec_message_bytes() -> None:
    assert unframe(SPEC_FRAME[:-1]) == SPEC_MESSAGE
    d = Deframer(decode_messages=False)
    assert d.feed(SPEC_FRAME) == [SPEC_MESSAGE]
    assert d.frames == 1 and d.dropped == 0


@pytest.mark.parametrize("limit", [4096, 252, 253, 254, 10, 1])
def test_a_message_of_exactly_the_limit_passes_with_the_worst_cobs_overhead(limit: int) -> None:
    body = _no_zero_body(limit)
    # n + 2 CRC bytes, one COBS code byte per 254 bytes and one more: the frame is as long as it can be
    assert len(frame_bytes(body)) - 1 == limit + 2 + (limit + 2) // 254 + 1
    d = Deframer(max_message_size=limit, decode_messages=False)
    assert d.feed(frame_bytes(body)) == [body]
    assert d.frames == 1 and d.dropped == 0


@pytest.mark.parametrize("limit", [4096, 504, 251, 252, 253, 254, 10, 1])
def test_one_byte_over_the_limit_is_an_oversize_frame(limit: int) -> None:
    d = Deframer(max_message_size=limit, decode_messages=False)
    out = d.feed(frame_bytes(_no_zero_body(limit + 1)) + frame_bytes(b"\x07"))
    assert dict(d.errors) == {"size": 1}
    # the receive buffer is bounded by the longest legal frame, exactly: so a zero-free message one byte too
    # long is refused while it is still being received, not after
    longest = limit + 2 + (limit + 2) // 254 + 1
    assert d.last_error == f"frame longer than {longest} bytes (max message {limit})"
    assert out == [b"\x07"]  # the frame after it still arrives


def test_the_default_limit_is_4096_bytes() -> None:
    """docs/PROTOCOL.md §2: 'The default maximum message size on a serial link is 4096 bytes'."""
    d = Deframer(decode_messages=False)
    assert d.feed(frame_bytes(_no_zero_body(4096))) == [_no_zero_body(4096)]
    d.feed(frame_bytes(_no_zero_body(4097)))
    assert d.errors["size"] == 1


@pytest.mark.parametrize("limit", [4096, 300])
def test_a_zero_heavy_message_over_the_limit_is_caught_after_cobs(limit: int) -> None:
    """COBS turns each 0x00 into one code byte, so limit+1 zeros still fit the frame bound (limit + CRC
    + overhead); the decoded length check must catch them, and exactly ``limit`` zeros must pass."""
    over = b"\x00" * (limit + 1)
    frame_bound = limit + 2 + (limit + 2) // 254 + 1
    assert len(frame_bytes(over)) - 1 <= frame_bound  # the frame bound alone would let it through
    d = Deframer(max_message_size=limit, decode_messages=False)
    assert d.feed(frame_bytes(over)) == []
    assert d.errors == {"size": 1}
    assert f"message of {limit + 1} bytes over the limit {limit}" in (d.last_error or "")
    assert d.feed(frame_bytes(b"\x00" * limit)) == [b"\x00" * limit]


def test_a_frame_holding_only_a_crc_is_short() -> None:
    # the CRC of no bytes is the initial value 0xFFFF; COBS(ff ff) = 03 ff ff
    assert frame_bytes(b"") == bytes.fromhex("03 ff ff 00")
    with pytest.raises(FramingError, match="frame too short: 2 byte") as info:
        unframe(bytes.fromhex("03 ff ff"))
    assert info.value.reason == "short"
    d = Deframer()
    assert d.feed(bytes.fromhex("03 ff ff 00") + frame(AFTER)) == [AFTER]
    assert dict(d.errors) == {"short": 1}


@pytest.mark.parametrize("content", ["01", "02 ff"])
def test_frames_shorter_than_a_crc_are_short(content: str) -> None:
    d = Deframer()
    assert d.feed(bytes.fromhex(content) + b"\x00" + frame(AFTER)) == [AFTER]
    assert dict(d.errors) == {"short": 1}


def test_a_one_byte_message_is_not_short() -> None:
    # 0xa0 (an empty CBOR map): CRC-16/CCITT-FALSE of it, computed by hand below from the definition
    crc = 0xFFFF
    for byte in b"\xa0":
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    raw = b"\xa0" + crc.to_bytes(2, "big")
    assert 0 not in raw
    d = Deframer(decode_messages=False)
    assert d.feed(bytes([len(raw) + 1]) + raw + b"\x00") == [b"\xa0"]
    # decoded, it is a message without its required key 0: a "decode" drop, not "short"
    d2 = Deframer()
    assert d2.feed(bytes([len(raw) + 1]) + raw + b"\x00" + frame(AFTER)) == [AFTER]
    assert dict(d2.errors) == {"decode": 1}


def test_back_to_back_delimiters_are_idle_fill_not_frames() -> None:
    d = Deframer()
    assert d.feed(b"\x00\x00\x00" + SPEC_FRAME + b"\x00\x00") == [d.feed(SPEC_FRAME)[0]]
    assert d.dropped == 0 and d.frames == 2


def test_oversize_then_good_frame_split_across_feeds() -> None:
    """The overflow state spans feed() calls: the rest of an oversize frame is dropped, the next passes."""
    d = Deframer(max_message_size=32)
    assert d.feed(b"\x01" * 40) == []
    assert d.feed(b"\x01" * 40) == []
    out = d.feed(b"\x00" + SPEC_FRAME)
    assert [m.category for m in out] == [Expression.HAPPY]
    assert d.errors == {"size": 1}
    assert "frame longer than 35 bytes (max message 32)" in (d.last_error or "")
