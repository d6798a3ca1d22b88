"""Bottle codec: literal bytes from docs/YARP.md and YARP's data_rep, bounds, and a fuzzed decoder."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ferhal.yarp import BottleError, Vocab, decode, encode, read_bottle, to_text


def h(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


def test_ok_vocab_is_the_bytes_yarp_sends() -> None:
    # docs/YARP.md: `[ok]` arrives as 09 01 00 00 01 00 00 00 6F 6B 00 00
    assert encode([Vocab("ok")]) == h("09 01 00 00 01 00 00 00 6F 6B 00 00")
    assert decode(h("09 01 00 00 01 00 00 00 6F 6B 00 00")) == [Vocab("ok")]


def test_all_string_list_is_specialised() -> None:
    # docs/YARP.md: real YARP sends 04 01 00 00 for an all-string list; strings have no NUL in 3.x
    assert encode(["L02"]) == h("04 01 00 00 01 00 00 00 03 00 00 00") + b"L02"
    assert encode(["set", "all", "hap"]) == h("04 01 00 00 03 00 00 00") + b"".join(
        struct.pack("<i", 3) + w for w in (b"set", b"all", b"hap"))


def test_data_rep_examples() -> None:
    # doc/data_rep.dox: primes as [4:257] [4:8] ...; (91 92 93) (this is a "good list") as 256 2 257 3 ... 260 4 ...
    primes = [2, 3, 5, 7, 11, 13, 17, 19]
    assert encode(primes) == struct.pack("<10i", 257, 8, *primes)
    nested = encode([[91, 92, 93], ["this", "is", "a", "good list"]])
    expected = struct.pack("<7i", 256, 2, 257, 3, 91, 92, 93) + struct.pack("<2i", 260, 4)
    expected += b"".join(struct.pack("<i", len(w)) + w for w in (b"this", b"is", b"a", b"good list"))
    assert nested == expected
    assert decode(nested) == [[91, 92, 93], ["this", "is", "a", "good list"]]


def test_generic_list_with_every_type_round_trips() -> None:
    items = [1, -5, 2**40, 2.5, "two words", b"\x00\xff", Vocab("fail"), [], [1, [2, "x"]]]
    data = encode(items)
    assert data[:4] == struct.pack("<i", 256)  # mixed types: generic list, each item tagged
    assert decode(data) == items


def test_yarp2_trailing_nul_is_stripped() -> None:
    assert decode(struct.pack("<iii", 260, 1, 4) + b"hap\0") == ["hap"]


def test_yarp4_float_numbering_is_tolerated() -> None:
    # YARP 4: FLOAT64 = 20 (3.x: 10), FLOAT32 = 10; a bottle only YARP 4 can read is read as YARP 4
    y4 = struct.pack("<iii", 256, 1, 20) + struct.pack("<d", 0.93)
    assert decode(y4) == [0.93]
    y3 = struct.pack("<iii", 256, 1, 10) + struct.pack("<d", 0.93)
    assert decode(y3) == [0.93]


def test_small_ints_and_float32() -> None:
    data = struct.pack("<ii", 256, 3) + struct.pack("<ib", 32, -2) + struct.pack("<ih", 64, 300) \
        + struct.pack("<if", 128, 1.5)
    assert decode(data) == [-2, 300, 1.5]


@pytest.mark.parametrize("data, words", [
    (b"", "truncated"),
    (struct.pack("<i", 5), "first tag is 5"),
    (struct.pack("<ii", 260, 0x7FFFFFFF), "impossible"),                  # absurd item count
    (struct.pack("<iii", 260, 1, 0x7FFFFFF0) + b"abc", "impossible"),       # absurd string length
    (struct.pack("<iii", 256, 1, 12) + struct.pack("<i", -1), "impossible"),  # negative blob length
    (struct.pack("<iii", 256, 1, 99), "unknown bottle tag 99"),
    (struct.pack("<iii", 260, 1, 1) + b"x" + b"junk", "bytes after"),
    (struct.pack("<ii", 256, 1) + struct.pack("<ii", 9, 0), "vocab"),
    (struct.pack("<iii", 260, 1, 2) + b"\xff\xfe", "not UTF-8"),
])
def test_bad_bottles_are_clear_errors(data: bytes, words: str) -> None:
    with pytest.raises(BottleError, match=words):
        decode(data)


def test_deep_nesting_is_refused() -> None:
    data = struct.pack("<ii", 256, 1) + struct.pack("<ii", 256, 1) * 40 + struct.pack("<ii", 256, 0)
    with pytest.raises(BottleError, match="nested deeper"):
        decode(data)


def test_stream_read_refuses_a_length_beyond_its_budget_before_reading() -> None:
    data = struct.pack("<iii", 260, 1, 1 << 30)
    pos = 0
    asked: list[int] = []

    def read(n: int) -> bytes:
        nonlocal pos
        asked.append(n)
        chunk = data[pos:pos + n]
        pos += n
        return chunk

    with pytest.raises(BottleError, match="impossible"):
        read_bottle(read, budget=4096)
    assert max(asked) == 4  # it never asked the socket for the gigabyte


def test_encode_refuses_what_has_no_bottle_type() -> None:
    for bad in ([True], [None], [2**70], [{"a": 1}], ["\ud800"]):
        with pytest.raises(BottleError):
            encode(bad)  # type: ignore[arg-type]
    with pytest.raises(BottleError, match="1 to 4 ASCII"):
        Vocab("toolong")


def test_text_form() -> None:
    assert to_text([Vocab("fail"), "command not recognized"]) == '[fail] "command not recognized"'
    assert to_text(["set", "all", "hap", 1, 2.5, [3], b"\x01\x02"]) == "set all hap 1 2.5 (3) {1 2}"


items = st.recursive(
    st.integers(-(2**63), 2**63 - 1) | st.floats(allow_nan=False)
    # no NUL (a trailing one is YARP 2's terminator, dropped) and no lone surrogates (not UTF-8)
    | st.text(st.characters(blacklist_characters="\0", blacklist_categories=("Cs",)), max_size=20)
    | st.binary(max_size=20) | st.text("abcdefghijklmnopqrstuvwxyz", min_size=1, max_size=4).map(Vocab),
    lambda children: st.lists(children, max_size=5), max_leaves=30)


@settings(max_examples=300, deadline=None)
@given(st.lists(items, max_size=8))
def test_round_trip(bottle: list) -> None:
    assert decode(encode(bottle)) == bottle


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=200))
def test_decoder_on_garbage_gives_a_bottle_or_a_bottle_error(data: bytes) -> None:
    try:
        items = decode(data)
    except BottleError:
        return
    again = encode(items)  # whatever it accepted is a bottle: it encodes and reads back the same
    assert encode(decode(again)) == again


@settings(max_examples=300, deadline=None)
@given(st.lists(items, min_size=1, max_size=6), st.data())
def test_decoder_on_mutated_bottles(bottle: list, data: st.DataObject) -> None:
    raw = bytearray(encode(bottle))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    try:
        decode(bytes(raw[:cut]))
    except BottleError:
        pass
