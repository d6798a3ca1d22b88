"""Every vector through the codec, and every valid one against the CDDL with pycddl."""

from __future__ import annotations

import re
from importlib.resources import files

import cbor2
import pycddl
import pytest

from ferhal.protocol import Deframer, ProtocolError, decode, encode, frame
from ferhal.protocol.testvectors import from_plain, load

VALID = load("valid.json")
ACCEPTED = load("accepted.json")
INVALID = load("invalid.json")
STREAMS = load("streams.json")
CDDL = (files("ferhal.protocol") / "ferhal.cddl").read_text(encoding="utf-8")
SCHEMAS = {kind: pycddl.Schema(f"root = {kind}\n" + CDDL) for kind in ("expression", "frame", "status")}


def test_spec_example_bytes() -> None:
    """docs/PROTOCOL.md's example encodes to exactly the bytes shown, unframed and framed."""
    from ferhal import Expression
    from ferhal.protocol import ExpressionMessage

    m = ExpressionMessage(seq=7, stamp=1700000000000000, source="esr9", category=Expression.HAPPY, confidence=0.875)
    assert encode(m).hex(" ") == "a6 00 01 01 07 02 1b 00 06 0a 24 18 1e 40 00 03 64 65 73 72 39 0a 01 0b f9 3b 00"
    assert len(encode(m)) == 27
    assert frame(m).hex(" ") == (
        "02 a6 06 01 01 07 02 1b 07 06 0a 24 18 1e 40 0c 03 64 65 73 72 39 0a 01 0b f9 3b 03 66 ee 00"
    )


@pytest.mark.parametrize("vec", VALID, ids=[v["name"] for v in VALID])
def test_valid_vector(vec: dict) -> None:
    msg = from_plain(vec["message"])
    data = bytes.fromhex(vec["hex"])
    assert encode(msg).hex() == vec["hex"]
    assert frame(msg).hex() == vec["framed"]
    assert decode(data) == msg
    assert Deframer().feed(bytes.fromhex(vec["framed"])) == [msg]
    # an implementation we did not write agrees on the content
    plain = cbor2.loads(data)
    assert plain[0] == msg.kind and plain[1] == msg.seq and plain[3] == msg.source


@pytest.mark.parametrize("vec", VALID, ids=[v["name"] for v in VALID])
def test_valid_vector_matches_cddl(vec: dict) -> None:
    SCHEMAS[vec["message"]["kind"]].validate_cbor(bytes.fromhex(vec["hex"]))


@pytest.mark.parametrize("vec", ACCEPTED, ids=[v["name"] for v in ACCEPTED])
def test_accepted_vector(vec: dict) -> None:
    """Non-deterministic but legal encodings decode; re-encoding gives the canonical form."""
    msg = decode(bytes.fromhex(vec["hex"]))
    assert msg == from_plain(vec["message"])
    assert encode(msg) == cbor2.dumps(cbor2.loads(encode(msg)), canonical=True)


@pytest.mark.parametrize("vec", ACCEPTED, ids=[v["name"] for v in ACCEPTED])
def test_accepted_vector_matches_cddl(vec: dict) -> None:
    SCHEMAS[vec["message"]["kind"]].validate_cbor(bytes.fromhex(vec["hex"]))


KEYWORDS = {
    "not-a-map": "map",
    "truncated": "truncated|more than the input holds",
    "trailing-bytes": "trailing",
    "indefinite-length": "indefinite",
    "tag": "tag",
    "missing-key": "missing required key",
    "out-of-range": "must",
    "wrong-type": "must",
    "bad-utf8": "UTF-8",
    "duplicate-key": "duplicate",
    "too-deep": "deeper",
    "bad-raw-size": "key 23",
    "malformed": "malformed|unexpected 'break'",
    "too-many-unknown-keys": "too many unknown keys",
}


def test_every_invalid_rule_has_a_keyword() -> None:
    assert {v["rule"] for v in INVALID} <= set(KEYWORDS)
    assert len(INVALID) >= 20


@pytest.mark.parametrize("vec", INVALID, ids=[v["name"] for v in INVALID])
def test_invalid_vector_error_names_the_rule(vec: dict) -> None:
    with pytest.raises(ProtocolError) as info:
        decode(bytes.fromhex(vec["hex"]))
    assert re.search(KEYWORDS[vec["rule"]], str(info.value)), (vec["rule"], str(info.value))


@pytest.mark.parametrize("vec", STREAMS, ids=[s["name"] for s in STREAMS])
@pytest.mark.parametrize("piece", [1, 3, 7, 64, 100000])
def test_stream_vector(vec: dict, piece: int) -> None:
    by_name = {v["name"]: from_plain(v["message"]) for v in VALID}
    d = Deframer(max_message_size=vec.get("max_message_size", 4096))
    data = bytes.fromhex(vec["hex"])
    got = []
    for i in range(0, len(data), piece):
        got += d.feed(data[i : i + piece])
    assert got == [by_name[n] for n in vec["messages"]]
    assert d.dropped == vec["dropped"]


def test_cddl_rejects_what_the_codec_rejects_where_cddl_can_say_it() -> None:
    """The schema is not vacuous: out-of-range values that CDDL can express fail validation."""
    schema = SCHEMAS["expression"]
    for name in ("category-8", "confidence-1.5", "confidence-negative", "votes-7", "source-33", "seq-2^32"):
        vec = next(v for v in INVALID if v["name"] == name)
        with pytest.raises(pycddl.ValidationError):
            schema.validate_cbor(bytes.fromhex(vec["hex"]))
