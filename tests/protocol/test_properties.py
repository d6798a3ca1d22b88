"""Property tests: valid messages round-trip; random and mutated bytes never escape ProtocolError."""

from __future__ import annotations

import cbor2
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ferhal import Expression
from ferhal.protocol import (
    Deframer,
    Encoding,
    ExpressionMessage,
    FrameMessage,
    ProtocolError,
    State,
    StatusMessage,
    decode,
    encode,
    frame,
)

FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

sources = st.from_regex(r"[a-z0-9_.\-]{1,32}", fullmatch=True)
u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
unit = st.floats(0.0, 1.0)
common = {"source": sources, "seq": u32, "stamp": u64}

expressions = st.builds(
    ExpressionMessage,
    category=st.sampled_from(Expression),
    confidence=st.none() | unit,
    votes=st.none() | st.lists(st.integers(0, 2**32), min_size=8, max_size=8),
    scores=st.none() | st.lists(unit, min_size=8, max_size=8),
    valence=st.none() | st.floats(-1.0, 1.0),
    arousal=st.none() | unit,
    face=st.none() | st.tuples(u32, u32, u32, u32),
    frame=st.none() | u64,
    raw=st.none() | st.sampled_from(Expression),
    **common,
)


@st.composite
def frames(draw: st.DrawFn) -> FrameMessage:
    enc = draw(st.sampled_from(Encoding))
    w, h = draw(st.integers(1, 16384)), draw(st.integers(1, 16384))
    if enc.is_raw:
        w, h = draw(st.integers(1, 24)), draw(st.integers(1, 24))
        data = draw(st.binary(min_size=w * h * enc.channels, max_size=w * h * enc.channels))
    else:
        data = draw(st.binary(min_size=1, max_size=300))
    return FrameMessage(width=w, height=h, encoding=enc, data=data, **{k: draw(v) for k, v in common.items()})


statuses = st.builds(
    StatusMessage,
    state=st.sampled_from(State),
    detail=st.none() | st.text(max_size=60),
    **common,
)
messages = expressions | frames() | statuses


@FAST
@given(messages)
def test_round_trip(msg: object) -> None:
    data = encode(msg)  # type: ignore[arg-type]
    assert decode(data) == msg
    # deterministic: cbor2's canonical re-encoding of the same content gives the same bytes
    assert cbor2.dumps(cbor2.loads(data), canonical=True) == data
    assert Deframer(max_message_size=1 << 20).feed(frame(msg)) == [msg]


@FAST
@given(st.binary(max_size=200))
def test_random_bytes_only_raise_protocol_error(data: bytes) -> None:
    try:
        msg = decode(data)
    except ProtocolError:
        return
    assert decode(encode(msg)) == msg  # whatever decodes is a valid message
    plain = cbor2.loads(data)  # and an implementation we did not write reads the same map
    assert isinstance(plain, dict) and plain[0] == int(msg.kind) and plain.get(1, 0) == msg.seq


@FAST
@given(messages, st.data())
def test_mutated_messages_only_raise_protocol_error(msg: object, data: st.DataObject) -> None:
    wire = bytearray(encode(msg))  # type: ignore[arg-type]
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "insert", "delete", "truncate"]))
        i = data.draw(st.integers(0, max(len(wire) - 1, 0)))
        if op == "flip" and wire:
            wire[i] ^= 1 << data.draw(st.integers(0, 7))
        elif op == "insert":
            wire.insert(i, data.draw(st.integers(0, 255)))
        elif op == "delete" and wire:
            del wire[i]
        else:
            del wire[i:]
    try:
        got = decode(bytes(wire))
    except ProtocolError:
        return
    assert decode(encode(got)) == got  # a mutation that still decodes gave a valid message


@FAST
@given(st.lists(st.binary(max_size=80), max_size=20), st.lists(messages, max_size=3))
def test_deframer_random_chunks_return(chunks: list[bytes], msgs: list[object]) -> None:
    d = Deframer(max_message_size=1 << 20)
    for c in chunks:
        d.feed(c)
    # after any garbage, a delimiter and then good frames come through intact
    out = d.feed(b"\x00" + b"".join(frame(m) for m in msgs))  # type: ignore[arg-type]
    assert out == msgs


@FAST
@given(st.lists(messages, min_size=1, max_size=4), st.data())
def test_deframer_mutated_stream(msgs: list[object], data: st.DataObject) -> None:
    stream = bytearray(b"".join(frame(m) for m in msgs))  # type: ignore[arg-type]
    i = data.draw(st.integers(0, len(stream) - 1))
    stream[i] ^= data.draw(st.integers(1, 255))
    d = Deframer(max_message_size=1 << 20)
    got = d.feed(bytes(stream))
    assert len(got) + d.dropped <= len(msgs) + 2
    assert all(m in msgs for m in got)
    # one corrupted byte harms only its own frame (and the next one, when it hit the delimiter): every other
    # frame must come through, in order. (A deframer that dropped everything passed the checks above.)
    ends = [0]
    for m in msgs:
        ends.append(ends[-1] + len(frame(m)))  # type: ignore[arg-type]
    hit = next(k for k in range(len(msgs)) if ends[k] <= i < ends[k + 1])
    harmed = {hit, hit + 1} if i == ends[hit + 1] - 1 else {hit}
    expected = [m for k, m in enumerate(msgs) if k not in harmed]
    it = iter(got)
    assert all(any(g == m for g in it) for m in expected), (hit, harmed, got)
    assert d.frames == len(got)
