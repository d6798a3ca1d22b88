"""protocol/cbor.py against literal bytes: RFC 8949 Appendix A's examples and the limits of docs/PROTOCOL.md §1.

Every expected value here is written out (hex from the RFC, or worked out by hand from its §3 rules), never
taken from the writer under test, so a wrong head boundary, float width or offset in an error fails a test.
"""

from __future__ import annotations

import array
import math

import pytest

from ferhal.protocol import ProtocolError
from ferhal.protocol.cbor import (
    MAX_DEPTH,
    Reader,
    Simple,
    Skipped,
    bstr_head,
    half,
    head,
    is_real,
    parse_bounded,
    parse_item,
    round_half,
    skip_item,
    tstr,
    uint,
)

# --------------------------------------------------------------------------- writing: heads (RFC 8949 §3)

HEADS = [  # (major, argument, hex): each length boundary of §3 on both sides
    (0, 0, "00"), (0, 23, "17"), (0, 24, "1818"), (0, 255, "18ff"), (0, 256, "190100"), (0, 65535, "19ffff"),
    (0, 65536, "1a00010000"), (0, 0xFFFFFFFF, "1affffffff"), (0, 1 << 32, "1b0000000100000000"),
    (0, (1 << 64) - 1, "1bffffffffffffffff"),
    (1, 0, "20"), (2, 0, "40"), (2, 24, "5818"), (3, 5, "65"), (3, 23, "77"), (3, 300, "79012c"),
    (4, 8, "88"), (4, 4, "84"), (4, 25, "9819"), (5, 1, "a1"), (5, 31, "b81f"),
    (6, 1, "c1"), (7, 20, "f4"),
]


@pytest.mark.parametrize("major, n, hexed", HEADS)
def test_head_is_the_shortest_form(major: int, n: int, hexed: str) -> None:
    assert head(major, n).hex() == hexed


@pytest.mark.parametrize("n, hexed", [(0, "00"), (1, "01"), (10, "0a"), (23, "17"), (24, "1818"), (25, "1819"),
                                      (100, "1864"), (255, "18ff"), (256, "190100"), (1000, "1903e8"),
                                      (1000000, "1a000f4240"), (1000000000000, "1b000000e8d4a51000"),
                                      (18446744073709551615, "1bffffffffffffffff")])
def test_uint_rfc_examples(n: int, hexed: str) -> None:
    assert uint(n).hex() == hexed


def test_bstr_head_and_tstr() -> None:
    assert bstr_head(0).hex() == "40" and bstr_head(4).hex() == "44" and bstr_head(24).hex() == "5818"
    assert bstr_head(256).hex() == "590100"
    assert tstr("").hex() == "60"
    assert tstr("a").hex() == "6161"
    assert tstr("IETF").hex() == "6449455446"
    assert tstr('"\\').hex() == "62225c"
    assert tstr("\u00fc").hex() == "62c3bc"
    assert tstr("\u6c34").hex() == "63e6b0b4"
    assert tstr("\U00010151").hex() == "64f0908591"
    assert tstr("x" * 24).hex() == "7818" + "78" * 24  # 24 bytes: the one-byte length form


@pytest.mark.parametrize("x, hexed", [(0.0, "f90000"), (-0.0, "f98000"), (1.0, "f93c00"), (1.5, "f93e00"),
                                      (65504.0, "f97bff"), (5.960464477539063e-08, "f90001"),
                                      (0.00006103515625, "f90400"), (-4.0, "f9c400"), (math.inf, "f97c00"),
                                      (-math.inf, "f9fc00"), (0.875, "f93b00")])
def test_half_rfc_examples(x: float, hexed: str) -> None:
    assert half(x).hex() == hexed


def test_round_half_rounds_to_binary16() -> None:
    assert round_half(0.1) == 0.0999755859375  # 0x2e66
    assert round_half(1.0) == 1.0
    assert round_half(1 / 3) == 0.333251953125  # 0x3555
    assert type(round_half(1)) is float


# --------------------------------------------------------------------------- reading: RFC 8949 Appendix A

DECODED = [
    ("00", 0), ("01", 1), ("0a", 10), ("17", 23), ("1818", 24), ("1819", 25), ("1864", 100), ("18ff", 255),
    ("1903e8", 1000), ("1a000f4240", 1000000), ("1b000000e8d4a51000", 1000000000000),
    ("1bffffffffffffffff", 18446744073709551615), ("20", -1), ("29", -10), ("37", -24), ("3818", -25),
    ("3863", -100), ("3903e7", -1000), ("3bffffffffffffffff", -18446744073709551616),
    ("f90000", 0.0), ("f93c00", 1.0), ("fb3ff199999999999a", 1.1), ("f93e00", 1.5), ("f97bff", 65504.0),
    ("fa47c35000", 100000.0), ("fa7f7fffff", 3.4028234663852886e38), ("fb7e37e43c8800759c", 1.0e300),
    ("f90001", 5.960464477539063e-08), ("f90400", 0.00006103515625), ("f9c400", -4.0),
    ("fbc010666666666666", -4.1), ("f97c00", math.inf), ("f9fc00", -math.inf), ("fa7f800000", math.inf),
    ("fb7ff0000000000000", math.inf),
    ("f4", False), ("f5", True), ("f6", None), ("f7", None),
    ("40", b""), ("4401020304", b"\x01\x02\x03\x04"), ("5818" + "ab" * 24, b"\xab" * 24),
    ("60", ""), ("6161", "a"), ("6449455446", "IETF"), ("62225c", '"\\'), ("62c3bc", "\u00fc"),
    ("63e6b0b4", "\u6c34"), ("64f0908591", "\U00010151"),
    ("80", []), ("83010203", [1, 2, 3]), ("8301820203820405", [1, [2, 3], [4, 5]]),
    ("98190102030405060708090a0b0c0d0e0f101112131415161718181819", list(range(1, 26))),
    ("a0", {}), ("a201020304", {1: 2, 3: 4}), ("a26161016162820203", {"a": 1, "b": [2, 3]}),
    ("826161a161626163", ["a", {"b": "c"}]),
    ("a56161614161626142616361436164614461656145", {"a": "A", "b": "B", "c": "C", "d": "D", "e": "E"}),
]


@pytest.mark.parametrize("hexed, value", DECODED, ids=[h for h, _ in DECODED])
def test_rfc_appendix_a_decodes(hexed: str, value: object) -> None:
    data = bytes.fromhex(hexed)
    got = Reader(data).read_item(0)
    assert got == value and type(got) is type(value)
    assert parse_item(data, 0, len(data), 0) == (value, len(data))
    assert skip_item(data, 0, len(data), 0) == len(data)  # the skipper walks the same item to its end


def test_negative_zero_and_nan_keep_their_bits() -> None:
    assert math.copysign(1.0, Reader(bytes.fromhex("f98000")).read_item(0)) == -1.0
    for hexed in ("f97e00", "fa7fc00000", "fb7ff8000000000000"):
        v = Reader(bytes.fromhex(hexed)).read_item(0)
        assert type(v) is float and math.isnan(v)


def test_simple_values() -> None:
    v = Reader(bytes.fromhex("f0")).read_item(0)  # simple(16): unassigned, one byte
    assert isinstance(v, Simple) and v.value == 16 and repr(v) == "simple(16)"
    v = Reader(bytes.fromhex("f8ff")).read_item(0)
    assert isinstance(v, Simple) and v.value == 255
    v = Reader(bytes.fromhex("f820")).read_item(0)
    assert isinstance(v, Simple) and v.value == 32
    assert skip_item(b"\xf8\x20", 0, 2, 0) == 2 and skip_item(b"\xf0", 0, 1, 0) == 1


def test_positions_after_items_inside_a_buffer() -> None:
    data = bytes.fromhex("ff 1903e8 61 61 f93c00 ff")
    assert parse_item(data, 1, 9, 0) == (1000, 4)
    assert parse_item(data, 4, 9, 0) == ("a", 6)
    assert parse_item(data, 6, 9, 0) == (1.0, 9)
    assert skip_item(data, 1, 9, 0) == 4 and skip_item(data, 4, 9, 0) == 6 and skip_item(data, 6, 9, 0) == 9


def test_reader_takes_bytes_bytearray_and_views() -> None:
    assert Reader(bytearray(b"\x83\x01\x02\x03")).read_item(0) == [1, 2, 3]
    assert Reader(memoryview(b"\x62\xc3\xbc")).read_item(0) == "\u00fc"
    wide = memoryview(array.array("H", [0x0141, 0x0041]))  # a view of 2-byte items: read as its 4 bytes
    r = Reader(wide)
    assert r.end == 4 and r.buf.format == "B"
    assert bytes(r.buf) == bytes(array.array("H", [0x0141, 0x0041]))
    r = Reader(b"\x01\x02")
    assert (r.read_item(0), r.pos, r.read_item(0), r.pos) == (1, 1, 2, 2)
    with pytest.raises(ProtocolError, match=r"^message must be bytes, got str$"):
        Reader("a1")  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match=r"^message must be bytes, got list$"):
        Reader([1])  # type: ignore[arg-type]


# --------------------------------------------------------------------------- rejections, with their messages

REJECTED = [
    ("", r"^truncated message: expected a data item at offset 0$"),
    ("18", r"^truncated message: need 1 byte\(s\) at offset 1, have 0$"),
    ("1900", r"^truncated message: need 2 byte\(s\) at offset 1, have 1$"),
    ("1a000000", r"^truncated message: need 4 byte\(s\) at offset 1, have 3$"),
    ("1b00000000000000", r"^truncated message: need 8 byte\(s\) at offset 1, have 7$"),
    ("f900", r"^truncated message: need 2 byte\(s\) at offset 1, have 1$"),
    ("fa0000", r"^truncated message: need 4 byte\(s\) at offset 1, have 2$"),
    ("6261", r"^truncated message: need 2 byte\(s\) at offset 1, have 1$"),
    ("4301", r"^truncated message: need 3 byte\(s\) at offset 1, have 1$"),
    ("7818", r"^truncated message: need 24 byte\(s\) at offset 2, have 0$"),
    ("8201", r"^array at offset 0 claims 2 items, more than the input holds$"),
    ("8301", r"^array at offset 0 claims 3 items, more than the input holds$"),
    ("a20102", r"^map at offset 0 claims 2 pairs, more than the input holds$"),
    ("a201020304", None),
    ("5f4001ff", r"^indefinite-length item at offset 0 is not allowed$"),
    ("7fff", r"^indefinite-length item at offset 0 is not allowed$"),
    ("9fff", r"^indefinite-length item at offset 0 is not allowed$"),
    ("bfff", r"^indefinite-length item at offset 0 is not allowed$"),
    ("ff", r"^unexpected 'break' byte 0xff at offset 0$"),
    ("1c", r"^malformed CBOR: reserved additional info 28 at offset 0$"),
    ("3d", r"^malformed CBOR: reserved additional info 29 at offset 0$"),
    ("fe", r"^malformed CBOR: reserved additional info 30 at offset 0$"),
    ("1f", r"^malformed CBOR: reserved additional info 31 at offset 0$"),
    ("3f", r"^malformed CBOR: reserved additional info 31 at offset 0$"),
    ("df", r"^malformed CBOR: reserved additional info 31 at offset 0$"),
    ("c000", r"^CBOR tag 0 at offset 0 is not allowed$"),
    ("d82000", r"^CBOR tag 32 at offset 0 is not allowed$"),
    ("f800", r"^malformed CBOR: two-byte simple value 0 < 32 at offset 0$"),
    ("f81f", r"^malformed CBOR: two-byte simple value 31 < 32 at offset 0$"),
    ("61ff", r"^text string at offset 0 is not valid UTF-8$"),
    ("62c328", r"^text string at offset 0 is not valid UTF-8$"),
    ("820061ff", r"^text string at offset 2 is not valid UTF-8$"),
    ("818180", r"^array at offset 2 nests deeper than the schema allows \(2\)$"),
    ("8181a0", r"^map at offset 2 nests deeper than the schema allows \(2\)$"),
    ("a101a102a0", r"^map at offset 4 nests deeper than the schema allows \(2\)$"),
    ("a18001", r"^map at offset 0 has a container as a key$"),
    ("a1a001", r"^map at offset 0 has a container as a key$"),
    ("a201020103", r"^map at offset 0 has duplicate key 1$"),
    ("8200a2616101616102", r"^map at offset 2 has duplicate key 'a'$"),
]


@pytest.mark.parametrize("hexed, message", REJECTED, ids=[h or "empty" for h, _ in REJECTED])
def test_parse_and_skip_reject_alike(hexed: str, message: str | None) -> None:
    data = bytes.fromhex(hexed)
    if message is None:  # the positive control of the claims above: exactly enough input is accepted
        assert parse_item(data, 0, len(data), 0) == ({1: 2, 3: 4}, 5) and skip_item(data, 0, len(data), 0) == 5
        return
    with pytest.raises(ProtocolError, match=message):
        parse_item(data, 0, len(data), 0)
    with pytest.raises(ProtocolError, match=message):
        skip_item(data, 0, len(data), 0)


def test_claims_exactly_the_input_are_accepted() -> None:
    assert parse_item(b"\x82\x01\x02", 0, 3, 0) == ([1, 2], 3)  # n == remaining: not "more than"
    assert parse_item(b"\xa1\x01\x02", 0, 3, 0) == ({1: 2}, 3)
    assert skip_item(b"\x82\x01\x02", 0, 3, 0) == 3 and skip_item(b"\xa1\x01\x02", 0, 3, 0) == 3
    assert parse_item(b"\x42\x01\x02", 0, 3, 0) == (b"\x01\x02", 3)
    assert skip_item(b"\x62\x61\x62", 0, 3, 0) == 3


def test_the_end_argument_bounds_reading() -> None:
    data = b"\x19\x01\x00\x00"
    with pytest.raises(ProtocolError, match=r"need 2 byte\(s\) at offset 1, have 1"):
        parse_item(data, 0, 2, 0)
    with pytest.raises(ProtocolError, match=r"expected a data item at offset 3"):
        parse_item(data, 3, 3, 0)
    with pytest.raises(ProtocolError, match=r"expected a data item at offset 5"):
        skip_item(data, 5, 4, 0)  # past the end: never an IndexError


def test_depth_limit_is_max_depth() -> None:
    assert MAX_DEPTH == 2  # docs/PROTOCOL.md §1: the message map and one array or map inside it
    assert parse_item(b"\x81\x00", 0, 2, 1) == ([0], 2)  # an array at depth 1 holding a scalar
    with pytest.raises(ProtocolError, match="nests deeper"):
        parse_item(b"\x80", 0, 1, 2)
    with pytest.raises(ProtocolError, match="nests deeper"):
        skip_item(b"\xa0", 0, 1, 2)
    assert parse_item(b"\x05", 0, 1, 2) == (5, 1)  # scalars have no depth
    assert skip_item(b"\x80", 0, 1, 1) == 1 and skip_item(b"\xa0", 0, 1, 1) == 1


# --------------------------------------------------------------------------- skipping long and mixed content

#: 20 scalar items of every width the skipper's runs cover, written out one by one
MIXED = [bytes.fromhex(h) for h in ("00", "17", "1818", "190100", "1a00010000", "1b0000000100000000", "20", "3818",
                                    "f93c00", "fa47c35000", "fb3ff199999999999a", "f4", "f5", "f6", "f7", "f820",
                                    "40", "4401020304", "60", "6449455446")]


def test_skip_long_arrays_of_mixed_scalars() -> None:
    items = MIXED * 50  # 1000 items, a two-byte count 0x03e8
    data = bytes.fromhex("9903e8") + b"".join(items)
    assert skip_item(data, 0, len(data), 0) == len(data)
    value, pos = parse_item(data, 0, len(data), 0)
    assert pos == len(data) and len(value) == 1000 and value[:4] == [0, 23, 24, 256]
    # the same with one bad item at each place a run could hide it
    for bad, message in ((bytes.fromhex("f81f"), "two-byte simple value 31"), (bytes.fromhex("61ff"), "UTF-8"),
                         (bytes.fromhex("c000"), "CBOR tag 0"), (bytes.fromhex("ff"), "'break'"),
                         (bytes.fromhex("1c"), "reserved additional info 28"), (bytes.fromhex("5f"), "indefinite")):
        for at in (0, 1, 511, 512, 999):
            broken = bytes.fromhex("9903e8") + b"".join(items[:at] + [bad] + items[at + 1:])
            with pytest.raises(ProtocolError, match=message):
                skip_item(broken, 0, len(broken), 0)
            with pytest.raises(ProtocolError, match=message):
                parse_item(broken, 0, len(broken), 0)


def test_skip_arrays_of_texts() -> None:
    ascii_run = b"".join(bytes((0x60 + k,)) + b"a" * k for k in range(24)) * 10  # 240 texts of 0..23 bytes
    data = bytes.fromhex("9900f0") + ascii_run
    assert skip_item(data, 0, len(data), 0) == len(data)
    utf8_run = bytes.fromhex("62c3bc") * 100 + bytes.fromhex("63e6b0b4") * 100  # non-ASCII, valid
    data = bytes.fromhex("9900c8") + utf8_run
    assert skip_item(data, 0, len(data), 0) == len(data)
    assert parse_item(data, 0, len(data), 0)[0] == ["\u00fc"] * 100 + ["\u6c34"] * 100
    bad = bytes.fromhex("9900c8") + bytes.fromhex("62c3bc") * 150 + bytes.fromhex("62c328") + bytes.fromhex(
        "62c3bc") * 49
    with pytest.raises(ProtocolError, match=rf"^text string at offset {3 + 150 * 3} is not valid UTF-8$"):
        skip_item(bad, 0, len(bad), 0)
    with pytest.raises(ProtocolError, match=rf"^text string at offset {3 + 150 * 3} is not valid UTF-8$"):
        parse_item(bad, 0, len(bad), 0)
    long_texts = (bytes.fromhex("7818") + b"b" * 24) * 40  # 24-byte texts: outside the short-text pattern
    data = bytes.fromhex("9828") + long_texts
    assert skip_item(data, 0, len(data), 0) == len(data)


def test_skip_counts_items_exactly() -> None:
    # an array claiming n items followed by one more item: the skipper must stop after exactly n
    for n in (1, 2, 3, 7, 8, 9, 15, 16, 17, 100, 4095, 4096, 4097, 5000):
        body = b"\x01" * n
        data = head(4, n) + body + b"\x02"
        end = len(head(4, n)) + n
        assert skip_item(data, 0, len(data), 0) == end, n
        mixed = head(4, n) + (bytes.fromhex("63e6b0b4") + b"\x05") * (n // 2) + b"\x05" * (n % 2) + b"\x02"
        assert skip_item(mixed, 0, len(mixed), 0) == len(mixed) - 1, n


def test_skip_nested_maps_read_their_keys() -> None:
    data = bytes.fromhex("a3 0100 0281 00 6161 f6")
    assert skip_item(data, 0, len(data), 0) == len(data)
    with pytest.raises(ProtocolError, match=r"^map at offset 1 has duplicate key 1$"):
        skip_item(bytes.fromhex("81 a2 0100 0102"), 0, 6, 0)
    with pytest.raises(ProtocolError, match=r"^map at offset 1 has a container as a key$"):
        skip_item(bytes.fromhex("00 a1 80 00"), 1, 4, 0)
    with pytest.raises(ProtocolError, match=r"^map at offset 0 claims 3 pairs, more than the input holds$"):
        skip_item(bytes.fromhex("a3 0102 0304 05"), 0, 6, 0)


def test_skip_long_text_checks_utf8_in_pieces() -> None:
    for n in (65535, 65536, 65537, 3 * 65536 + 5):
        text = b"a" * (n - 2) + "\u00e9".encode()  # the two-byte character across a piece boundary for some n
        data = head(3, n) + text
        assert skip_item(data, 0, len(data), 0) == len(data), n
    split = b"a" * 65535 + "\u6c34".encode() + b"a" * 10  # a 3-byte character across the 65536 boundary
    data = head(3, len(split)) + split
    assert skip_item(data, 0, len(data), 0) == len(data)
    cut = b"a" * 65600 + b"\xe6\xb0"  # ends inside a character: only the final check sees it
    data = head(3, len(cut)) + cut
    with pytest.raises(ProtocolError, match=r"^text string at offset 0 is not valid UTF-8$"):
        skip_item(data, 0, len(data), 0)
    bad_mid = b"a" * 70000 + b"\xff" + b"a" * 70000
    data = b"\x00" + head(3, len(bad_mid)) + bad_mid
    with pytest.raises(ProtocolError, match=r"^text string at offset 1 is not valid UTF-8$"):
        skip_item(data, 1, len(data), 0)


# --------------------------------------------------------------------------- parse_bounded and Skipped

def test_parse_bounded_builds_up_to_max_items() -> None:
    eight = bytes.fromhex("88 0001020304050607")
    assert parse_bounded(eight, 0, 9, 1, 8) == ([0, 1, 2, 3, 4, 5, 6, 7], 9)
    s, pos = parse_bounded(eight, 0, 9, 1, 7)
    assert isinstance(s, Skipped) and (s.major, s.count, len(s), pos) == (4, 8, 8, 9)
    assert repr(s) == "<array of 8 items, not read>"
    big = bytes.fromhex("9819") + bytes(range(24)) + b"\x18\x18"  # 25 items, a one-byte count
    s, pos = parse_bounded(big, 0, len(big), 1, 24)
    assert isinstance(s, Skipped) and s.count == 25 and pos == len(big)
    assert parse_bounded(big, 0, len(big), 1, 25) == (list(range(25)), len(big))
    wide = bytes.fromhex("990100") + b"\x00" * 256
    s, pos = parse_bounded(wide, 0, len(wide), 1, 64)
    assert isinstance(s, Skipped) and s.count == 256 and pos == len(wide)
    m = bytes.fromhex("a3 0001 0203 0405")
    s, pos = parse_bounded(m, 0, 7, 1, 2)
    assert isinstance(s, Skipped) and (s.major, s.count, pos) == (5, 3, 7) and repr(s) == "<map of 3 pairs, not read>"
    assert parse_bounded(m, 0, 7, 1, 3) == ({0: 1, 2: 3, 4: 5}, 7)
    assert parse_bounded(b"\x05", 0, 1, 1, 0) == (5, 1)  # scalars are never skipped
    assert parse_bounded(b"\x62ab", 0, 3, 1, 0) == ("ab", 3)


def test_parse_bounded_still_rejects() -> None:
    with pytest.raises(ProtocolError, match=r"^indefinite-length item at offset 0 is not allowed$"):
        parse_bounded(b"\x9f\xff", 0, 2, 1, 0)
    with pytest.raises(ProtocolError, match="reserved additional info 28"):
        parse_bounded(b"\x9c", 0, 1, 1, 0)
    with pytest.raises(ProtocolError, match=r"^truncated message: need 2 byte\(s\) at offset 1, have 1$"):
        parse_bounded(b"\x99\x01", 0, 2, 1, 0)
    with pytest.raises(ProtocolError, match=r"^array at offset 0 claims 65 items, more than the input holds$"):
        parse_bounded(b"\x98\x41\x00", 0, 3, 1, 64)
    with pytest.raises(ProtocolError, match="nests deeper"):
        parse_bounded(bytes.fromhex("88 0001020304050681"), 0, 9, 1, 7)  # skipped, but an item in it is too deep
    with pytest.raises(ProtocolError, match="expected a data item at offset 0"):
        parse_bounded(b"", 0, 0, 1, 8)


def test_is_real() -> None:
    assert is_real(1.0) and is_real(-0.0) and is_real(math.inf)
    assert not is_real(math.nan) and not is_real(1) and not is_real(True) and not is_real("1.0")


# --------------------------------------------------------------------------- the skipper agrees with the reader

FILLERS = [b"\x00" * 8, b"\x61" * 8, b"\xff" * 8, bytes(range(8)), b"\x18\x20" * 4, b"\xf8" * 8]


def _verdict(fn, data: bytes) -> object:
    try:
        out = fn(data, 0, len(data), 0)
    except ProtocolError as exc:
        return str(exc)
    return out if isinstance(out, int) else out[1]


@pytest.mark.parametrize("first", range(256), ids=lambda b: f"{b:02x}")
def test_skip_item_rejects_exactly_what_parse_item_rejects(first: int) -> None:
    """Every initial byte, inside an array of 64 items (where the skipper reads runs of scalars with a regular
    expression) and after each filler: the skipper ends at the same offset or fails with the same message."""
    for filler in FILLERS:
        data = head(4, 64) + (bytes((first,)) + filler) * 8 + b"\x00" * 64
        assert _verdict(skip_item, data) == _verdict(parse_item, data), filler.hex()
        inside = head(4, 64) + b"\x00" * 31 + (bytes((first,)) + filler) + b"\x00" * 40
        assert _verdict(skip_item, inside) == _verdict(parse_item, inside), filler.hex()


def test_long_form_heads_of_short_strings_inside_arrays() -> None:
    # 58 02 / 78 02: a byte or text string of 2 with a one-byte length (legal, not shortest): 4 bytes, not 25
    body = (bytes.fromhex("58 02 aa bb") + bytes.fromhex("78 02 61 62") + b"\x01" * 30) * 4
    data = head(4, 4 * 32) + body + b"\x02"
    assert skip_item(data, 0, len(data), 0) == len(data) - 1
    assert parse_item(data, 0, len(data), 0)[0][:3] == [b"\xaa\xbb", "ab", 1]


@pytest.mark.parametrize("unit", ["78 03 61 61 61", "58 03 aa bb cc"], ids=["text", "bytes"])
def test_a_run_of_long_form_strings_is_counted_item_by_item(unit: str) -> None:
    # 78 03 / 58 03: a 3-byte string with a one-byte length: 5 bytes an item, so 5 such items are 25 bytes,
    # exactly what a wrong "head + 24 bytes" rule would take for one; the array is followed by more of them
    item = bytes.fromhex(unit)
    data = head(4, 64) + item * 64 * 5
    assert skip_item(data, 0, len(data), 0) == 2 + 64 * 5  # the head 98 40, then 64 items
    assert parse_item(data, 0, len(data), 0)[1] == 2 + 64 * 5


def test_parse_bounded_reads_every_count_width() -> None:
    twenty_three = bytes.fromhex("97") + b"\x00" * 23  # the largest count in the head byte
    assert parse_bounded(twenty_three, 0, 24, 1, 64) == ([0] * 23, 24)
    s, pos = parse_bounded(twenty_three, 0, 24, 1, 22)
    assert isinstance(s, Skipped) and s.count == 23 and pos == 24
    for count_head in ("9a 00 00 00 41", "9b 00 00 00 00 00 00 00 41"):  # 65 items, 4- and 8-byte counts
        data = bytes.fromhex(count_head) + b"\x00" * 65
        s, pos = parse_bounded(data, 0, len(data), 1, 64)
        assert isinstance(s, Skipped) and s.count == 65 and pos == len(data), count_head
        assert parse_bounded(data, 0, len(data), 1, 65) == ([0] * 65, len(data))


def test_the_largest_uint_is_2_to_the_64_minus_1() -> None:
    from ferhal.protocol import StatusMessage, decode, encode
    from ferhal.protocol.cbor import UINT64_MAX

    assert UINT64_MAX == 18446744073709551615  # RFC 8949 §3.1: major type 0 holds 0..2^64-1
    top = StatusMessage(seq=0, stamp=18446744073709551615, source="x", state=1)
    data = encode(top)
    assert bytes.fromhex("02 1b ff ff ff ff ff ff ff ff") in data and decode(data) == top
    with pytest.raises(ProtocolError):
        StatusMessage(seq=0, stamp=18446744073709551616, source="x", state=1)
