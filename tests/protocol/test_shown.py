"""What a robot shows (docs/PROTOCOL.md §1, keys 19, 24, 25): vectors, CDDL, and readers that predate the keys."""

from __future__ import annotations

from importlib.resources import files

import cbor2
import pycddl
import pytest

from ferhal.protocol import Expression, ExpressionMessage, ProtocolError, codec, decode, encode, frame
from ferhal.protocol.messages import Kind
from ferhal.protocol.testvectors import from_plain, load

EXTENSIONS = load("extensions.json")
CDDL = (files("ferhal.protocol") / "ferhal.cddl").read_text(encoding="utf-8")
SCHEMA = pycddl.Schema("root = expression\n" + CDDL)
IDS = [v["name"] for v in EXTENSIONS]


def test_the_vectors_cover_every_new_key() -> None:
    keys = set()
    for vec in EXTENSIONS:
        keys |= set(cbor2.loads(bytes.fromhex(vec["hex"])))
    assert {19, 24, 25} <= keys


@pytest.mark.parametrize("vec", EXTENSIONS, ids=IDS)
def test_shown_vector_round_trips(vec: dict) -> None:
    msg = from_plain(vec["message"])
    assert encode(msg).hex() == vec["hex"]
    assert frame(msg).hex() == vec["framed"]
    assert decode(bytes.fromhex(vec["hex"])) == msg


@pytest.mark.parametrize("vec", EXTENSIONS, ids=IDS)
def test_shown_vector_matches_cddl(vec: dict) -> None:
    SCHEMA.validate_cbor(bytes.fromhex(vec["hex"]))


def test_spec_example_of_the_icub_shown_message() -> None:
    """docs/PROTOCOL.md's example: Happy shown on the iCub, L02 R02 M0B S70, 41.25 ms after capture."""
    m = ExpressionMessage(source="icub", seq=3, stamp=1700000000000000, category=Expression.HAPPY,
                          commands=("L02", "R02", "M0B", "S70"), shown_at=1700000000041250)
    assert encode(m).hex(" ") == (
        "a7 00 01 01 03 02 1b 00 06 0a 24 18 1e 40 00 03 64 69 63 75 62 0a 01 13 84 63 4c 30 32 63 52 30 32 "
        "63 4d 30 42 63 53 37 30 18 19 1b 00 06 0a 24 18 1e e1 22"
    )
    plain = cbor2.loads(encode(m))
    assert plain[19] == ["L02", "R02", "M0B", "S70"] and plain[25] == 1700000000041250


def test_colours_map_is_in_deterministic_key_order() -> None:
    """RFC 8949 §4.2.1: map keys sorted by their encoded bytes (shorter text first)."""
    m = ExpressionMessage(source="p", category=0, stamp=0, colours={"ChestLeds": 0x00FF00, "a": 1, "FaceLeds": 2})
    assert list(cbor2.loads(encode(m))[24]) == ["a", "FaceLeds", "ChestLeds"]
    assert m.colour_map == {"a": 1, "FaceLeds": 2, "ChestLeds": 0x00FF00}


@pytest.mark.parametrize("vec", EXTENSIONS, ids=IDS)
def test_a_decoder_that_predates_the_keys_ignores_them(vec: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """Today's decoder knows keys 0..18 of an expression; with only those the message decodes as "older"."""
    before = {k: f for k, f in codec._BY_KEY[Kind.EXPRESSION].items() if k <= 18}
    monkeypatch.setitem(codec._BY_KEY, Kind.EXPRESSION, before)
    assert decode(bytes.fromhex(vec["hex"])) == from_plain(vec["older"])


@pytest.mark.parametrize(
    "fields, what",
    [
        ({"commands": ()}, "1..16"),
        ({"commands": tuple(f"L{i:02X}" for i in range(17))}, "1..16"),
        ({"commands": ("x" * 65,)}, "1..64"),
        ({"commands": "L02"}, "array"),
        ({"colours": {"FaceLeds": 0x1000000}}, "0..16777215"),
        ({"colours": {"": 1}}, "1..32"),
        ({"colours": {f"g{i}": 1 for i in range(17)}}, "1..16"),
        ({"shown_at": -1}, "0.."),
    ],
)
def test_out_of_range_shown_fields_are_refused(fields: dict, what: str) -> None:
    with pytest.raises(ProtocolError, match=what.replace(".", r"\.")):
        ExpressionMessage(source="icub", category=1, **fields)


@pytest.mark.parametrize(
    "key, value, words",
    [(19, 7, "array of text"), (19, [1], "array of text"), (24, ["FaceLeds"], "map of text"),
     (24, {"FaceLeds": "red"}, "map of text"), (25, "now", "unsigned")],
)
def test_new_decoder_refuses_wrong_types_under_the_new_keys(key: int, value: object, words: str) -> None:
    data = cbor2.dumps({0: 1, 1: 0, 2: 0, 3: "icub", 10: 1, key: value}, canonical=True)
    with pytest.raises(ProtocolError, match=words):
        decode(data)
