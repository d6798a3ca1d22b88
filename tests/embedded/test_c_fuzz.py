"""Fuzzing the C decoder and deframer under ASan + UBSan, and checking it against the Python codec."""

from __future__ import annotations

import random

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
from ferhal.protocol.testvectors import from_plain, load

SEEDS = [bytes.fromhex(v["hex"]) for name in ("valid.json", "accepted.json", "invalid.json") for v in load(name)]
SEEDS = [s for s in SEEDS if len(s) < 2000]


def _mutate(rnd: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rnd.randint(1, 4)):
        op = rnd.randrange(6)
        if op == 0 and b:
            b[rnd.randrange(len(b))] ^= 1 << rnd.randrange(8)
        elif op == 1 and b:
            b[rnd.randrange(len(b))] = rnd.choice([0x00, 0x17, 0x18, 0x1B, 0x1F, 0x3F, 0x7F, 0x9F, 0xBF, 0xC0,
                                                   0xF4, 0xF5, 0xF9, 0xFA, 0xFB, 0xFF, rnd.randrange(256)])
        elif op == 2:
            b.insert(rnd.randrange(len(b) + 1), rnd.randrange(256))
        elif op == 3 and b:
            del b[rnd.randrange(len(b))]
        elif op == 4 and b:
            b = b[: rnd.randrange(len(b))]
        else:
            other = rnd.choice(SEEDS)
            i = rnd.randrange(len(other) + 1)
            b[rnd.randrange(len(b) + 1) :] = other[i:]
    return bytes(b)


def _random_message(rnd: random.Random) -> bytes:
    """A valid message with random fields, encoded by the Python codec."""
    common = {"source": rnd.choice(["a", "esr9", "cam0", "x.y-z_1"]), "seq": rnd.getrandbits(rnd.choice([3, 16, 32])),
              "stamp": rnd.getrandbits(rnd.choice([5, 40, 64]))}
    k = rnd.randrange(3)
    if k == 0:
        opt = {"confidence": rnd.random(), "valence": rnd.uniform(-1, 1), "votes": [rnd.randrange(9)] * 8,
               "face": [rnd.getrandbits(12) for _ in range(4)], "raw": rnd.randrange(8), "frame": rnd.getrandbits(20)}
        kw = {key: v for key, v in opt.items() if rnd.random() < 0.4}
        return encode(ExpressionMessage(category=rnd.randrange(8), **kw, **common))
    if k == 1:
        return encode(FrameMessage(width=2, height=1, encoding=Encoding.MONO8, data=b"\x01\x02", **common))
    return encode(StatusMessage(state=rnd.randrange(3), detail=rnd.choice([None, "", "lost", "é"]), **common))


def _cases(n: int, seed: int) -> list[bytes]:
    rnd = random.Random(seed)
    out = list(SEEDS)
    while len(out) < n:
        r = rnd.random()
        if r < 0.25:
            out.append(_random_message(rnd))
        elif r < 0.45:
            b = bytearray(_random_message(rnd))
            b[rnd.randrange(len(b))] ^= 1 << rnd.randrange(8)
            out.append(bytes(b))
        elif r < 0.75:
            out.append(_mutate(rnd, rnd.choice(SEEDS)))
        elif r < 0.9:
            out.append(bytes(rnd.randrange(256) for _ in range(rnd.randrange(40))))
        else:  # deep or wide structures
            out.append(bytes([0xA1, 0x18, 0x40]) + bytes([0x81]) * rnd.randrange(1, 6) + b"\x01")
    return out


def _python_verdict(data: bytes) -> str:
    try:
        decode(data)
    except ProtocolError:
        return "err"
    return "ok"


def _python_quirk(data: bytes) -> bool:
    """Inputs the Python codec accepts only because Python equates True/1.0 with the key 1 (see the report)."""
    try:
        m = cbor2.loads(data)
    except Exception:
        return False
    return isinstance(m, dict) and any(type(k) is not int for k in m)


def test_fuzz_decoder_and_deframer_under_sanitizers(asan_driver) -> None:
    """A few thousand mutated and random inputs: no sanitizer report, an answer for each, Python's verdict."""
    cases = _cases(4000, seed=20261212)
    answers = asan_driver.batch(["X " + c.hex() for c in cases])
    disagree = []
    for data, answer in zip(cases, answers, strict=True):
        verdict = answer.split()[0]
        assert verdict in ("ok", "err"), answer
        if verdict != _python_verdict(data) and not _python_quirk(data):
            disagree.append((data.hex(), answer))
    assert not disagree, disagree[:10]
    assert sum(a.startswith("ok") for a in answers) > 1000  # the generator does reach valid messages


def test_fuzz_streams_against_the_python_deframer(asan_driver, to_fields) -> None:
    """Streams of good frames with corrupted, cut and inserted bytes: the same messages and drop counts."""
    rnd = random.Random(7)
    msgs = [from_plain(v["message"]) for v in load("valid.json") if len(v["hex"]) < 4000]
    for _ in range(150):
        stream = bytearray()
        for _ in range(rnd.randint(1, 6)):
            f = bytearray(frame(rnd.choice(msgs)))
            if rnd.random() < 0.4:
                f = bytearray(_mutate(rnd, bytes(f)))
            stream += f
        if rnd.random() < 0.3:
            stream += bytes(rnd.randrange(256) for _ in range(rnd.randrange(20)))
        d = Deframer(max_message_size=4096)
        want = d.feed(bytes(stream))
        chunk = rnd.choice([0, 1, 3, 64])
        lines = asan_driver.stream(f"S {chunk} 4098 {bytes(stream).hex()}")
        assert [line[4:] for line in lines if line.startswith("msg ")] == [to_fields(m) for m in want]
        assert lines[-1].split()[1] == f"dropped={d.dropped}", bytes(stream).hex()


# ------------------------------------------------------------------ hypothesis: C and Python agree

sources = st.from_regex(r"[a-z0-9_.\-]{1,32}", fullmatch=True)
common = {"source": sources, "seq": st.integers(0, 2**32 - 1), "stamp": st.integers(0, 2**64 - 1)}
unit = st.floats(0.0, 1.0)
expressions = st.builds(
    ExpressionMessage,
    category=st.sampled_from(Expression),
    confidence=st.none() | unit,
    votes=st.none() | st.lists(st.integers(0, 2**64 - 1), min_size=8, max_size=8),
    scores=st.none() | st.lists(unit, min_size=8, max_size=8),
    valence=st.none() | st.floats(-1.0, 1.0),
    arousal=st.none() | unit,
    face=st.none() | st.tuples(*[st.integers(0, 2**64 - 1)] * 4),
    frame=st.none() | st.integers(0, 2**64 - 1),
    raw=st.none() | st.sampled_from(Expression),
    **common,
)


@st.composite
def frames(draw: st.DrawFn) -> FrameMessage:
    enc = draw(st.sampled_from(Encoding))
    if enc.is_raw:
        w, h = draw(st.integers(1, 12)), draw(st.integers(1, 12))
        data = draw(st.binary(min_size=w * h * enc.channels, max_size=w * h * enc.channels))
    else:
        w, h = draw(st.integers(1, 16384)), draw(st.integers(1, 16384))
        data = draw(st.binary(min_size=1, max_size=300))
    return FrameMessage(width=w, height=h, encoding=enc, data=data, **{k: draw(v) for k, v in common.items()})


statuses = st.builds(StatusMessage, state=st.sampled_from(State), detail=st.none() | st.text(max_size=80), **common)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(msg=expressions | frames() | statuses)
def test_c_and_python_agree_on_generated_messages(asan_driver, to_fields, msg) -> None:
    data = encode(msg)
    assert asan_driver.ask("E " + to_fields(msg, floats="f32")) == "ok " + data.hex()
    assert asan_driver.ask("D " + data.hex()) == "ok " + to_fields(msg)
    assert asan_driver.ask("EF " + to_fields(msg, floats="f32")) == "ok " + frame(msg).hex()


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(x=st.floats(-1.0, 1.0, width=32), signed=st.booleans())
def test_c_rounds_reals_like_python(asan_driver, to_fields, x, signed) -> None:
    """Any float32 in range encodes to Python's half (single-rounding; no double rounding in C)."""
    kw = {"valence": x} if signed else {"confidence": abs(x)}
    exact = ExpressionMessage(category=Expression.SAD, source="h", seq=1, stamp=2)
    line = to_fields(exact, floats="f32") + " " + " ".join(
        f"{k}={__import__('struct').pack('>f', v).hex()}" for k, v in kw.items()
    )
    assert asan_driver.ask("E " + line) == "ok " + encode(exact.replace(**kw)).hex()
