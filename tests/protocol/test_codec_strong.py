"""protocol/codec.py against literal bytes written from docs/PROTOCOL.md §1 and RFC 8949 §4.2.1, and every
decode rejection with its exact message.

The expected hex below was written by hand from the key tables (and cross-checked once with cbor2, an
independent decoder); nothing here uses encode() as its own oracle.
"""

from __future__ import annotations

import pytest

from ferhal.protocol import Expression, ExpressionMessage, FrameMessage, ProtocolError, StatusMessage, decode, encode
from ferhal.protocol.codec import KNOWN_KEYS, MAX_NESTED_PAIRS, MAX_UNKNOWN_KEYS

# every optional field of an expression, each with a value at a head boundary
FULL_HEX = (
    "b0"  # 16 pairs
    " 00 01"  # kind 1
    " 01 1a ff ff ff ff"  # seq 2^32 - 1
    " 02 01"  # stamp 1
    " 03 67 61 2e 62 2d 63 5f 39"  # source "a.b-c_9"
    " 0a 07"  # category 7 (contempt)
    " 0b f9 38 00"  # confidence 0.5
    " 0c 88 00 01 02 03 04 05 06 18 1e"  # votes [0..6, 30]
    " 0d 88 f9 30 00 f9 34 00 f9 00 00 f9 00 00 f9 00 00 f9 38 00 f9 30 00 f9 00 00"  # scores
    " 0e f9 b8 00"  # valence -0.5
    " 0f f9 3a 00"  # arousal 0.75
    " 10 84 0a 14 19 01 2c 19 01 90"  # face [10, 20, 300, 400]
    " 11 1a 00 01 00 00"  # frame 65536
    " 12 03"  # raw 3
    " 13 81 63 4d 30 42"  # commands ["M0B"]
    " 18 18 a2 61 62 01 62 61 61 1a 00 ff ff ff"  # colours {"b": 1, "aa": 0xFFFFFF}: shorter key first
    " 18 19 18 18"  # shown_at 24
)
FULL = ExpressionMessage(seq=0xFFFFFFFF, stamp=1, source="a.b-c_9", category=Expression.CONTEMPT, confidence=0.5,
                         votes=(0, 1, 2, 3, 4, 5, 6, 30), scores=(0.125, 0.25, 0.0, 0.0, 0.0, 0.5, 0.125, 0.0),
                         valence=-0.5, arousal=0.75, face=(10, 20, 300, 400), frame=65536, raw=3, commands=("M0B",),
                         colours={"aa": 0xFFFFFF, "b": 1}, shown_at=24)
FRAME_HEX = "a8 00 02 01 00 02 00 03 63 63 61 6d 14 02 15 01 16 04 17 42 00 ff"
FRAME = FrameMessage(seq=0, stamp=0, source="cam", width=2, height=1, encoding=4, data=b"\x00\xff")
STATUS_HEX = "a6 00 03 01 01 02 02 03 61 6e 18 1e 02 18 1f 78 18" + " 78" * 24
STATUS = StatusMessage(seq=1, stamp=2, source="n", state=2, detail="x" * 24)


@pytest.mark.parametrize("msg, hexed", [(FULL, FULL_HEX), (FRAME, FRAME_HEX), (STATUS, STATUS_HEX)],
                         ids=["expression", "frame", "status"])
def test_every_field_encodes_to_the_written_bytes_and_back(msg: object, hexed: str) -> None:
    data = bytes.fromhex(hexed)
    assert encode(msg) == data  # type: ignore[arg-type]
    assert decode(data) == msg
    assert decode(bytearray(data)) == msg and decode(memoryview(data)) == msg


def test_decoded_field_values() -> None:
    m = decode(bytes.fromhex(FULL_HEX))
    assert isinstance(m, ExpressionMessage)
    assert (m.seq, m.stamp, m.source, m.category, m.raw, m.frame, m.shown_at) == (
        0xFFFFFFFF, 1, "a.b-c_9", Expression.CONTEMPT, 3, 65536, 24)
    assert (m.confidence, m.valence, m.arousal) == (0.5, -0.5, 0.75)
    assert tuple(m.votes) == (0, 1, 2, 3, 4, 5, 6, 30) and tuple(m.face) == (10, 20, 300, 400)
    assert tuple(m.scores) == (0.125, 0.25, 0.0, 0.0, 0.0, 0.5, 0.125, 0.0)
    assert tuple(m.commands) == ("M0B",) and m.colour_map == {"b": 1, "aa": 0xFFFFFF}
    f = decode(bytes.fromhex(FRAME_HEX))
    assert (f.width, f.height, f.encoding, f.data) == (2, 1, 4, b"\x00\xff") and type(f.data) is bytes
    s = decode(bytes.fromhex(STATUS_HEX))
    assert (s.state, s.detail) == (2, "x" * 24)


def test_single_and_double_floats_are_accepted_for_reals() -> None:
    # confidence 0.5 as a single (fa 3f000000) and as a double (fb 3fe0000000000000)
    base = "a6 00 01 01 00 02 00 03 61 78 0a 01 0b"
    assert decode(bytes.fromhex(base + " fa 3f 00 00 00")).confidence == 0.5
    assert decode(bytes.fromhex(base + " fb 3f e0 00 00 00 00 00 00")).confidence == 0.5


def test_unknown_keys_are_ignored_whatever_their_value() -> None:
    # a status with keys 4 (below 32, unused), 64 and 1000 holding a map, an array and a text
    data = bytes.fromhex("a8 00 03 01 00 02 00 03 61 78 18 1e 01 04 a1 01 02 18 40 82 01 02 19 03 e8 62 68 69")
    assert decode(data) == StatusMessage(seq=0, stamp=0, source="x", state=1)
    assert {4, 64, 1000}.isdisjoint(KNOWN_KEYS)
    assert KNOWN_KEYS == frozenset({0, 1, 2, 3, *range(10, 20), 24, 25, 20, 21, 22, 23, 30, 31})


def test_a_message_map_with_a_one_byte_count() -> None:
    # 24 pairs: a status (5 keys) and 19 unknown keys 40..58 of value 0; the head is b8 18
    keys = "".join(f" 18 {k:02x} 00" for k in range(40, 59))
    data = bytes.fromhex("b8 18 00 03 01 00 02 00 03 61 78 18 1e 01" + keys)
    assert decode(data) == StatusMessage(seq=0, stamp=0, source="x", state=1)


STATUS_BODY = "00 03 01 00 02 00 03 61 78 18 1e 01"  # kind 3, seq 0, stamp 0, source "x", state 1 (5 pairs)

REJECTED = [
    ("", "empty message: expected a CBOR map"),
    ("c0 a0", "CBOR tag at offset 0 is not allowed: a message is an untagged map"),
    ("d8 20 a0", "CBOR tag at offset 0 is not allowed: a message is an untagged map"),
    ("80", "message must be a CBOR map, got major type 4 (0x80)"),
    ("01", "message must be a CBOR map, got major type 0 (0x01)"),
    ("61 61", "message must be a CBOR map, got major type 3 (0x61)"),
    ("bf ff", "indefinite-length item at offset 0 is not allowed"),
    ("b8", "truncated message: need 1 byte(s) at offset 1, have 0"),
    ("a2 00 03", "map at offset 0 claims 2 pairs, more than the input holds"),
    ("b8 03 00 03 01 00", "map at offset 0 claims 3 pairs, more than the input holds"),
    ("a5 " + STATUS_BODY + " 00", "1 trailing byte(s) after the message at offset 13"),
    ("a5 " + STATUS_BODY + " 00 00 00", "3 trailing byte(s) after the message at offset 13"),
    ("a4 01 00 02 00 03 61 78 18 1e 01", "missing required key 0 (kind)"),
    ("a1 00 04", "key 0 (kind) = 4: must be 1 (expression), 2 (frame) or 3 (status)"),
    ("a1 00 00", "key 0 (kind) = 0: must be 1 (expression), 2 (frame) or 3 (status)"),
    ("a1 00 80", "key 0 (kind) = []: must be 1 (expression), 2 (frame) or 3 (status)"),
    ("a1 00 f9 3c 00", "key 0 (kind) = 1.0: must be 1 (expression), 2 (frame) or 3 (status)"),
    ("a4 00 01 01 00 02 00 03 61 78", "missing required key 10 (category) in an expression message"),
    ("a3 00 01 02 00 03 61 78", "missing required key 1 (seq) in an expression message"),
    ("a3 00 01 01 00 03 61 78", "missing required key 2 (stamp) in an expression message"),
    ("a3 00 01 01 00 02 00", "missing required key 3 (source) in an expression message"),
    ("a4 00 03 01 00 02 00 03 61 78", "missing required key 30 (state) in a status message"),
    ("a7 00 02 01 00 02 00 03 61 78 14 01 15 01 16 04", "missing required key 23 (data) in a frame message"),
    ("a7 00 02 01 00 02 00 03 61 78 15 01 16 04 17 41 00", "missing required key 20 (width) in a frame message"),
    ("a7 00 02 01 00 02 00 03 61 78 14 01 16 04 17 41 00", "missing required key 21 (height) in a frame message"),
    ("a7 00 02 01 00 02 00 03 61 78 14 01 15 01 17 41 00", "missing required key 22 (encoding) in a frame message"),
    # a pair that eats the rest of the input: the next key or value is missing, not an IndexError
    ("a2 00 19 00 03", "truncated message: expected a data item at offset 5"),
    ("a1 19 00 05", "truncated message: expected a data item at offset 4"),
    # containers inside a key or a field's array are one level deeper than the message map allows
    ("a1 81 81 00 00", "array at offset 2 nests deeper than the schema allows (2)"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 0c 88 81 00 00 00 00 00 00 00 00",
     "array at offset 14 nests deeper than the schema allows (2)"),
    # key types
    ("a1 20 00", "map key -1: keys must be unsigned integers"),
    ("a1 61 61 00", "map key 'a': keys must be unsigned integers"),
    ("a1 f5 00", "map key True: keys must be unsigned integers"),
    ("a1 f9 00 00 00", "map key 0.0: keys must be unsigned integers"),
    ("a1 80 00", "map key []: keys must be unsigned integers"),
    ("a1 a0 00", "map key {}: keys must be unsigned integers"),
    ("a2 00 03 00 01", "map at offset 0 has duplicate key 0"),
    ("a6 " + STATUS_BODY + " 18 1e 02", "map at offset 0 has duplicate key 30"),
    # wire types of known keys
    ("a5 00 03 01 f9 3c 00 02 00 03 61 78 18 1e 01", "key 1 (seq) = 1.0: must be an unsigned integer"),
    ("a5 00 03 01 00 02 61 61 03 61 78 18 1e 01", "key 2 (stamp) = 'a': must be an unsigned integer"),
    ("a5 00 03 01 00 02 00 03 61 78 18 1e f4", "key 30 (state) = False: must be an unsigned integer"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 0b 01", "key 11 (confidence) = 1: must be a float (half, single or double)"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 0e f5", "key 14 (valence) = True: must be a float (half, single or double)"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 0c 87 00 00 00 00 00 00 00",
     "key 12 (votes) has 7 items: must have exactly 8"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 0c 89 00 00 00 00 00 00 00 00 00",
     "key 12 (votes) has 9 items: must have exactly 8"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 0c 88 00 00 00 00 00 00 00 20",
     "key 12 (votes) = [0, 0, 0, 0, 0, 0, 0, -1]: must be an array of 8 unsigned integers"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 0c 88 00 00 00 00 00 00 00 f9 00 00",
     "key 12 (votes) = [0, 0, 0, 0, 0, 0, 0, 0.0]: must be an array of 8 unsigned integers"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 0c a0", "key 12 (votes) = {}: must be an array of 8 unsigned integers"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 0d 88 00 00 00 00 00 00 00 00",
     "key 13 (scores) = [0, 0, 0, 0, 0, 0, 0, 0]: must be an array of 8 floats"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 10 83 00 00 00", "key 16 (face) has 3 items: must have exactly 4"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 10 84 00 00 00 61 61",
     "key 16 (face) = [0, 0, 0, 'a']: must be an array of 4 unsigned integers"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 13 82 61 61 01",
     "key 19 (commands) = ['a', 1]: must be an array of text strings"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 13 61 61", "key 19 (commands) = 'a': must be an array of text strings"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 18 18 a1 61 61 20",
     "key 24 (colours) = {'a': -1}: must be a map of text strings to unsigned integers"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 18 18 a1 01 01",
     "key 24 (colours) = {1: 1}: must be a map of text strings to unsigned integers"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 18 18 a1 61 61 f9 00 00",
     "key 24 (colours) = {'a': 0.0}: must be a map of text strings to unsigned integers"),
    ("a6 00 01 01 00 02 00 03 61 78 0a 01 18 18 80",
     "key 24 (colours) = []: must be a map of text strings to unsigned integers"),
]


@pytest.mark.parametrize("hexed, message", REJECTED, ids=[m for _, m in REJECTED])
def test_each_rejection_says_what_and_where(hexed: str, message: str) -> None:
    with pytest.raises(ProtocolError) as err:
        decode(bytes.fromhex(hexed))
    assert str(err.value) == message


def test_long_values_are_cut_in_the_message() -> None:
    # commands = 16 integers 1000: the repr is longer than 60 characters, so it is cut to 57 + "..."
    data = bytes.fromhex("a6 00 01 01 00 02 00 03 61 78 0a 01 13 90" + " 19 03 e8" * 16)
    with pytest.raises(ProtocolError) as err:
        decode(data)
    shown = repr([1000] * 16)[:57] + "..."
    assert str(err.value) == f"key 19 (commands) = {shown}: must be an array of text strings"
    # exactly 60 characters: shown whole
    sixty = "a" * 58  # repr 'aaa...' is 60 characters
    data = bytes.fromhex("a5 00 03 01 00 02 78 3a" + " 61" * 58 + " 03 61 78 18 1e 01")
    with pytest.raises(ProtocolError) as err:
        decode(data)
    assert str(err.value) == f"key 2 (stamp) = {sixty!r}: must be an unsigned integer"


def test_an_array_too_long_for_any_field_is_refused_unbuilt() -> None:
    # votes with 65 items (more than a field reads, 64): checked, not built, then refused as the wrong shape
    data = bytes.fromhex("a6 00 01 01 00 02 00 03 61 78 0a 01 0c 98 41" + " 00" * 65)
    with pytest.raises(ProtocolError) as err:
        decode(data)
    assert str(err.value) == "key 12 (votes) = <array of 65 items, not read>: must be an array of 8 unsigned integers"
    data = bytes.fromhex("a6 00 01 01 00 02 00 03 61 78 0a 01 0c 98 40" + " 00" * 64)  # 64 items: built
    with pytest.raises(ProtocolError) as err:
        decode(data)
    assert str(err.value) == "key 12 (votes) has 64 items: must have exactly 8"


# --------------------------------------------------------------------------- decode bounds (docs/PROTOCOL.md §1)

def _status_with_unknown(count: int) -> bytes:
    """A status with ``count`` unknown keys 64, 65, ... each holding 0."""
    n = 5 + count
    head = bytes((0xA0 + n,)) if n < 24 else bytes((0xB8, n))
    return head + bytes.fromhex(STATUS_BODY) + b"".join(bytes((0x18, 64 + k, 0)) for k in range(count))


def test_at_most_32_unknown_keys() -> None:
    assert MAX_UNKNOWN_KEYS == 32 and MAX_NESTED_PAIRS == 32
    assert decode(_status_with_unknown(32)).state == 1
    with pytest.raises(ProtocolError) as err:
        decode(_status_with_unknown(33))
    assert str(err.value) == ("map at offset 0 has too many unknown keys (key 96 is number 33): a message may hold "
                              "at most 32")


def test_unused_key_numbers_below_32_count_as_unknown() -> None:
    # keys 4..9, 26..29 are unused: 10 of them plus 23 keys from 64 make 33 unknown keys
    small = [4, 5, 6, 7, 8, 9, 26, 27, 28, 29]
    body = bytes.fromhex(STATUS_BODY) + b"".join(bytes((k, 0)) for k in small[:4])
    body += b"".join(bytes((0x18, k, 0)) for k in small[4:])  # 24+ keys need the one-byte form
    body += b"".join(bytes((0x18, 64 + k, 0)) for k in range(23))
    data = bytes((0xB8, 5 + 33)) + body
    with pytest.raises(ProtocolError, match=r"too many unknown keys \(key 86 is number 33\)"):
        decode(data)
    assert decode(bytes((0xB8, 5 + 32)) + body[:-3]).state == 1


def _nested(pairs: int, head: bytes | None = None) -> bytes:
    """A status whose unknown key 64 holds a map of ``pairs`` pairs (uint keys 0.., value 0)."""
    if head is None:
        head = bytes((0xA0 + pairs,)) if pairs < 24 else bytes((0xB8, pairs))
    inner = head + b"".join(bytes((k, 0)) if k < 24 else bytes((0x18, k, 0)) for k in range(pairs))
    return bytes.fromhex("a6") + bytes.fromhex(STATUS_BODY) + bytes.fromhex("18 40") + inner


def test_a_nested_map_holds_at_most_32_pairs() -> None:
    assert decode(_nested(32)).state == 1
    with pytest.raises(ProtocolError) as err:
        decode(_nested(33))
    assert str(err.value) == ("map at offset 15 has 33 pairs: a map inside a message may hold at most 32 "
                              "(too many unknown keys)")
    # the same 33 pairs with a two-byte count (b9 00 21): still refused from the head
    with pytest.raises(ProtocolError, match=r"^map at offset 15 has 33 pairs"):
        decode(_nested(33, head=bytes.fromhex("b9 00 21")))
    assert decode(_nested(3, head=bytes.fromhex("b9 00 03"))).state == 1  # long form, few pairs: fine


def test_a_nested_map_claiming_more_than_the_input_is_truncated_first() -> None:
    data = bytes.fromhex("a6") + bytes.fromhex(STATUS_BODY) + bytes.fromhex("18 40 b8 40 00 00")  # 64 pairs claimed
    with pytest.raises(ProtocolError) as err:
        decode(data)
    assert str(err.value) == "map at offset 15 claims 64 pairs, more than the input holds"


def test_a_map_as_a_key_is_bounded_before_it_is_refused() -> None:
    big_key = bytes.fromhex("b8 21") + b"".join(bytes((k, 0)) if k < 24 else bytes((0x18, k, 0)) for k in range(33))
    with pytest.raises(ProtocolError, match=r"^map at offset 1 has 33 pairs: a map inside a message may hold"):
        decode(bytes.fromhex("a1") + big_key + b"\x00")
    with pytest.raises(ProtocolError, match=r"^map key \{0: 0\}: keys must be unsigned integers$"):
        decode(bytes.fromhex("a1 a1 00 00 00"))


def test_encode_refuses_what_is_not_a_message() -> None:
    with pytest.raises(ProtocolError) as err:
        encode(5)  # type: ignore[arg-type]
    assert str(err.value) == "cannot encode int: not a protocol v1 message"


def test_a_nested_map_count_in_eight_bytes_is_bounded_too() -> None:
    with pytest.raises(ProtocolError, match=r"^map at offset 15 has 33 pairs"):
        decode(_nested(33, head=bytes.fromhex("bb 00 00 00 00 00 00 00 21")))
    with pytest.raises(ProtocolError, match=r"^map at offset 15 has 33 pairs"):
        decode(_nested(33, head=bytes.fromhex("ba 00 00 00 21")))


def test_a_nested_map_of_33_pairs_that_fills_the_input_exactly_is_refused() -> None:
    # 33 one-byte keys (0..23 and -1..-9) with one-byte values: 66 bytes, the last thing in the message
    keys = list(range(24)) + list(range(0x20, 0x29))
    inner = bytes.fromhex("b8 21") + b"".join(bytes((k, 0)) for k in keys)
    data = bytes.fromhex("a6") + bytes.fromhex(STATUS_BODY) + bytes.fromhex("18 40") + inner
    assert len(inner) == 2 + 66
    with pytest.raises(ProtocolError, match=r"^map at offset 15 has 33 pairs: a map inside a message may hold"):
        decode(data)
    ok = bytes.fromhex("a6") + bytes.fromhex(STATUS_BODY) + bytes.fromhex("18 40 b8 20") + b"".join(
        bytes((k, 0)) for k in keys[:32])
    assert decode(ok).state == 1  # 32 pairs filling the input: accepted


def test_decode_reads_a_view_of_wider_items_as_its_bytes() -> None:
    import array

    data = bytes.fromhex("a6 " + STATUS_BODY + " 18 40 00")  # 16 bytes (an unknown key 64 pads to an even length)
    wide = array.array("H")
    wide.frombytes(data)
    assert decode(memoryview(wide)) == StatusMessage(seq=0, stamp=0, source="x", state=1)
    assert decode(bytearray(data)) == decode(data)


def test_a_message_map_of_23_pairs_and_a_nested_map_of_23() -> None:
    # 23 pairs: the largest count in the head byte itself (b7), no argument byte
    keys = "".join(f" 18 {k:02x} 00" for k in range(40, 58))  # 18 unknown keys
    assert decode(bytes.fromhex("b7 " + STATUS_BODY + keys)).state == 1
    assert decode(_nested(23)).state == 1  # b7 inside a message
    assert decode(_nested(24)).state == 1  # b8 18: the first count with an argument byte


def test_a_non_shortest_key_is_still_its_number() -> None:
    # key 0 written as 18 00 and key 3 as 19 00 03 (legal CBOR, not deterministic): still kind and source
    data = bytes.fromhex("a5 18 00 03 01 00 02 00 19 00 03 61 78 18 1e 01")
    assert decode(data) == StatusMessage(seq=0, stamp=0, source="x", state=1)


def test_a_nested_map_claiming_more_than_the_input_after_a_long_prefix() -> None:
    # 33 pairs claimed with 40 bytes left, after 60 bytes of message: "truncated", not "too many pairs"
    prefix = bytes.fromhex("a7") + bytes.fromhex(STATUS_BODY) + bytes.fromhex("18 40 58 2c") + b"\x00" * 44
    data = prefix + bytes.fromhex("18 41 b8 21") + b"\x00" * 40
    with pytest.raises(ProtocolError) as err:
        decode(data)
    assert str(err.value) == f"map at offset {len(prefix) + 2} claims 33 pairs, more than the input holds"


def test_a_value_shown_at_61_characters_is_cut() -> None:
    # a stamp given as a text of 59 characters: its repr is 61 long, over the 60 shown whole
    data = bytes.fromhex("a5 00 03 01 00 02 78 3b" + " 61" * 59 + " 03 61 78 18 1e 01")
    with pytest.raises(ProtocolError) as err:
        decode(data)
    assert str(err.value) == f"key 2 (stamp) = {repr('a' * 59)[:57]}...: must be an unsigned integer"
