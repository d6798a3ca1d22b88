"""COBS, CRC and the incremental Deframer."""

from __future__ import annotations

import os

import pytest

from ferhal import Expression
from ferhal.protocol import (
    Deframer,
    ExpressionMessage,
    FramingError,
    StatusMessage,
    cobs_decode,
    cobs_encode,
    crc16,
    encode,
    frame,
    frame_bytes,
    unframe,
)


def test_crc_check_value() -> None:
    assert crc16(b"123456789") == 0x29B1


@pytest.mark.parametrize(
    ("raw", "cobs"),
    [  # the examples of the COBS literature
        ("00", "0101"),
        ("0000", "010101"),
        ("11220033", "03112202 33".replace(" ", "")),
        ("11223344", "0511223344"),
        ("11000000", "02110101 01".replace(" ", "")),
    ],
)
def test_cobs_known_answers(raw: str, cobs: str) -> None:
    assert cobs_encode(bytes.fromhex(raw)).hex() == cobs
    assert cobs_decode(bytes.fromhex(cobs)).hex() == raw


@pytest.mark.parametrize("n", [0, 1, 253, 254, 255, 508, 509, 1000])
def test_cobs_long_runs(n: int) -> None:
    data = bytes((i % 255) + 1 for i in range(n))
    enc = cobs_encode(data)
    assert 0 not in enc
    assert cobs_decode(enc) == data
    data0 = data + b"\x00" + data
    assert cobs_decode(cobs_encode(data0)) == data0


def test_cobs_errors() -> None:
    with pytest.raises(FramingError, match="COBS"):
        cobs_decode(b"\x05\x01")
    with pytest.raises(FramingError, match="COBS"):
        cobs_decode(b"\x03\x00\x01")


def test_unframe_crc_error() -> None:
    body = b"\xa1\x00\x01"
    good = frame_bytes(body)[:-1]
    assert unframe(good) == body
    bad = bytearray(cobs_decode(good))
    bad[0] ^= 0x20
    with pytest.raises(FramingError, match="CRC mismatch") as info:
        unframe(cobs_encode(bytes(bad)))
    assert info.value.reason == "crc"


def test_deframer_byte_by_byte_and_counts() -> None:
    msgs = [ExpressionMessage(category=Expression(i % 8), seq=i, stamp=i) for i in range(20)]
    stream = b"".join(frame(m) for m in msgs)
    d = Deframer()
    got = []
    for i in range(len(stream)):
        got += d.feed(stream[i : i + 1])
    assert got == msgs and d.frames == 20 and d.dropped == 0


def test_deframer_resyncs_after_every_kind_of_bad_frame() -> None:
    good = ExpressionMessage(category=Expression.SAD, stamp=1)
    status = StatusMessage(state=1, stamp=2)
    f = frame(good)
    body = encode(good)
    bad_crc = cobs_encode(body + (crc16(body) ^ 0x0100).to_bytes(2, "big")) + b"\x00"
    stream = (
        bytes(bad_crc) + f                       # CRC error, then a good frame
        + b"\x09\x01\x02\x00" + frame(status)    # COBS error (group past the end)
        + b"\x02" * 9000 + b"\x00" + f           # oversize, then good
        + frame_bytes(b"\x82\x01\x02") + f       # CRC fine but not a message
        + b"\x01\x00" + f                        # a frame too short for a CRC
    )
    d = Deframer(max_message_size=4096)
    got = []
    for i in range(0, len(stream), 13):
        got += d.feed(stream[i : i + 13])
    assert got == [good, status, good, good, good]
    assert dict(d.errors) == {"crc": 1, "cobs": 1, "size": 1, "decode": 1, "short": 1}
    assert d.dropped == 5 and d.last_error


def test_deframer_memory_is_bounded() -> None:
    d = Deframer(max_message_size=64)
    for _ in range(100):
        assert d.feed(os.urandom(4096).replace(b"\x00", b"\x01")) == []
    assert len(d._buf) <= d._max_frame
    assert d.feed(b"\x00" + frame(StatusMessage(state=0, stamp=0))) == [StatusMessage(state=0, stamp=0)]
    assert d.errors["size"] == 1


def test_deframer_raw_mode_and_small_limit() -> None:
    m = StatusMessage(state=1, stamp=3, detail="x" * 100)
    d = Deframer(max_message_size=50, decode_messages=False)
    assert d.feed(frame(m)) == []
    assert d.errors["size"] == 1
    # raw mode hands back the message bytes as sent: docs/PROTOCOL.md's example frame and its 27 bytes
    d2 = Deframer(decode_messages=False)
    spec_frame = bytes.fromhex(
        "02 a6 06 01 01 07 02 1b 07 06 0a 24 18 1e 40 0c 03 64 65 73 72 39 0a 01 0b f9 3b 03 66 ee 00")
    assert d2.feed(spec_frame) == [
        bytes.fromhex("a6 00 01 01 07 02 1b 00 06 0a 24 18 1e 40 00 03 64 65 73 72 39 0a 01 0b f9 3b 00")]
    with pytest.raises(ValueError):
        Deframer(max_message_size=0)


@pytest.mark.parametrize(
    ("hexmsg", "key"),
    [
        ("a10080", r"key 0 \(kind\)"),
        ("a100a0", r"key 0 \(kind\)"),
        ("a20081000101", r"key 0 \(kind\)"),
        # an expression message whose source (key 3) is an array / a map (found by fuzzing the decoder)
        ("a500010107020003a00a01", r"key 3 \(source\)"),
        ("a500010107020003800a01", r"key 3 \(source\)"),
    ],
)
def test_a_container_where_a_scalar_belongs_is_a_protocol_error(hexmsg: str, key: str) -> None:
    # an array or map value is unhashable: set/dict lookups on it must not raise TypeError
    from ferhal.protocol import ProtocolError, decode

    with pytest.raises(ProtocolError, match=key):
        decode(bytes.fromhex(hexmsg))
    good = ExpressionMessage(category=Expression.HAPPY, source="t", seq=1, stamp=1)
    d = Deframer()
    assert d.feed(frame_bytes(bytes.fromhex(hexmsg)) + frame(good)) == [good]
    assert d.dropped == 1
