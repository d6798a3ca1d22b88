"""Message construction, validation and the Expression enum."""

from __future__ import annotations

import math

import pytest

import ferhal
from ferhal import Expression, FerhalError
from ferhal.protocol import (
    Encoding,
    ExpressionMessage,
    FrameMessage,
    ProtocolError,
    State,
    StatusMessage,
    decode,
    encode,
    next_seq,
    now_us,
)


def test_expression_enum() -> None:
    assert [e.name for e in Expression] == [
        "NEUTRAL", "HAPPY", "SAD", "SURPRISE", "FEAR", "DISGUST", "ANGER", "CONTEMPT",
    ]
    assert Expression.from_name("happy") is Expression.HAPPY
    assert Expression.from_name("Contempt") is Expression.CONTEMPT
    assert Expression.from_name(" SURPRISE ") is Expression.SURPRISE
    assert Expression("anger") is Expression.ANGER
    assert Expression.parse("3") is Expression.SURPRISE
    assert Expression.parse(6) is Expression.ANGER
    with pytest.raises(FerhalError, match="unknown expression 'joy'"):
        Expression.from_name("joy")
    with pytest.raises(FerhalError, match="out of range"):
        Expression.parse(8)


def test_error_family() -> None:
    assert issubclass(ProtocolError, FerhalError)
    assert issubclass(ferhal.FramingError, ProtocolError)
    for cls in (ferhal.ConfigError, ferhal.DriverError, ferhal.ModelError):
        assert issubclass(cls, FerhalError)


def test_messages_are_immutable() -> None:
    m = ExpressionMessage(category=Expression.SAD, source="x")
    with pytest.raises(AttributeError):
        m.category = Expression.HAPPY  # type: ignore[misc]
    assert m.replace(category=Expression.HAPPY).category is Expression.HAPPY
    with pytest.raises(ProtocolError, match="key 10"):
        m.replace(category=9)


def test_floats_are_rounded_to_half_on_construction() -> None:
    m = ExpressionMessage(category=1, confidence=0.1, valence=-0.3333, scores=[0.1] * 8)
    assert m.confidence == 0.0999755859375
    assert decode(encode(m)) == m
    assert m.category is Expression.HAPPY


def test_defaults() -> None:
    before = now_us()
    m = StatusMessage(state=State.ONLINE)
    assert m.source == "ferhal" and m.seq == 0 and before <= m.stamp <= now_us()
    assert next_seq(2**32 - 1) == 0 and next_seq(5) == 6


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"category": 8}, r"key 10 \(category\) = 8: must be in 0\.\.7"),
        ({"category": 1, "confidence": 1.01}, r"key 11 \(confidence\)"),
        ({"category": 1, "confidence": math.nan}, r"key 11"),
        ({"category": 1, "confidence": "high"}, r"must be a real number"),
        ({"category": 1, "votes": [1] * 7}, r"key 12 \(votes\) has 7 items"),
        ({"category": 1, "scores": "abcdefgh"}, r"key 13 \(scores\)"),
        ({"category": 1, "face": [1, 2, 3, -4]}, r"key 16 \(face\) = -4"),
        ({"category": 1, "source": "Bad Name"}, r"key 3 \(source\)"),
        ({"category": 1, "source": ""}, r"key 3 \(source\)"),
        ({"category": 1, "seq": 2**32}, r"key 1 \(seq\)"),
        ({"category": 1, "stamp": -1}, r"key 2 \(stamp\)"),
        ({"category": True}, r"key 10"),
    ],
)
def test_expression_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ProtocolError, match=match):
        ExpressionMessage(**kwargs)


def test_frame_validation() -> None:
    FrameMessage(width=2, height=2, encoding=Encoding.RGB8, data=bytes(12))
    with pytest.raises(ProtocolError, match="needs exactly 12"):
        FrameMessage(width=2, height=2, encoding=Encoding.RGB8, data=bytes(11))
    with pytest.raises(ProtocolError, match="key 20"):
        FrameMessage(width=0, height=2, encoding=Encoding.JPEG, data=b"x")
    with pytest.raises(ProtocolError, match="is empty"):
        FrameMessage(width=1, height=1, encoding=Encoding.PNG, data=b"")
    with pytest.raises(ProtocolError, match="byte string"):
        FrameMessage(width=1, height=1, encoding=Encoding.PNG, data="x")  # type: ignore[arg-type]
    f = FrameMessage(width=1, height=1, encoding=Encoding.MONO8, data=bytearray(b"\x07"))
    assert f.data == b"\x07" and type(f.data) is bytes
    assert "1 bytes" in repr(f)


def test_status_validation() -> None:
    StatusMessage(state=2, detail="x" * 256)
    with pytest.raises(ProtocolError, match="at most 256"):
        StatusMessage(state=2, detail="é" * 129)
    with pytest.raises(ProtocolError, match="key 30"):
        StatusMessage(state=3)


def test_frame_data_is_copied_once() -> None:
    """Decoding a frame from bytes keeps one copy; from a memoryview, one copy out of it."""
    data = bytes(range(256)) * 1200
    f = FrameMessage(width=640, height=480, encoding=Encoding.MONO8, data=data)
    assert f.data is data  # construction from bytes does not copy
    wire = encode(f)
    view = memoryview(wire)
    g = decode(view)
    assert g.data == data and type(g.data) is bytes
    h = decode(bytearray(wire))
    assert h == f


def test_decode_rejects_non_bytes() -> None:
    with pytest.raises(ProtocolError, match="must be bytes"):
        decode("a600")  # type: ignore[arg-type]
