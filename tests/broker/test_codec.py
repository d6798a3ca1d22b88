"""The MQTT packet codec: round trips of all 14 packet types, spec rules, and a fuzzed decoder."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ferhal import ProtocolError
from ferhal.broker import codec
from ferhal.broker.codec import MalformedPacket, StreamDecoder, decode_body, encode, parse_fixed_header

ALL_PACKETS = [
    codec.Connect(
        client_id="c1",
        clean_session=False,
        keep_alive=30,
        will_topic="w/t",
        will_payload=b"bye",
        will_qos=2,
        will_retain=True,
        username="ü",
        password=b"\x00pw",
    ),
    codec.Connect(client_id="", clean_session=True),
    codec.Connack(return_code=5, session_present=False),
    codec.Connack(return_code=0, session_present=True),
    codec.Publish("a/b", b"x" * 300, qos=0, retain=True),
    codec.Publish("a/ü", b"", qos=1, dup=True, packet_id=1),
    codec.Publish("a", b"\x00\xff", qos=2, packet_id=65535),
    codec.Puback(7),
    codec.Pubrec(8),
    codec.Pubrel(9),
    codec.Pubcomp(10),
    codec.Subscribe(11, [("a/+", 0), ("#", 2), ("$SYS/#", 1)]),
    codec.Suback(11, [0, 2, 0x80]),
    codec.Unsubscribe(12, ["a/+", "b"]),
    codec.Unsuback(12),
    codec.Pingreq(),
    codec.Pingresp(),
    codec.Disconnect(),
]


def _decode_one(data: bytes) -> codec.Packet:
    d = StreamDecoder()
    out = d.feed(data)
    assert len(out) == 1 and d.buffered == 0
    return out[0]


@pytest.mark.parametrize("packet", ALL_PACKETS, ids=lambda p: type(p).__name__)
def test_every_packet_type_round_trips(packet: codec.Packet) -> None:
    data = encode(packet)
    assert _decode_one(data) == packet
    assert codec.PacketType(data[0] >> 4).name == type(packet).__name__.upper()


def test_all_fourteen_types_covered() -> None:
    assert {type(p).__name__.upper() for p in ALL_PACKETS} == {t.name for t in codec.PacketType}


@pytest.mark.parametrize(
    ("n", "encoded"),
    [
        (0, b"\x00"),
        (127, b"\x7f"),
        (128, b"\x80\x01"),
        (16383, b"\xff\x7f"),
        (16384, b"\x80\x80\x01"),
        (2097151, b"\xff\xff\x7f"),
        (2097152, b"\x80\x80\x80\x01"),
        (268435455, b"\xff\xff\xff\x7f"),
    ],
)
def test_remaining_length_boundaries(n: int, encoded: bytes) -> None:
    """The spec's table 2.4 boundaries, both ways."""
    assert codec.encode_remaining_length(n) == encoded
    assert parse_fixed_header(b"\x30" + encoded) == (0x30, n, 1 + len(encoded))


def test_remaining_length_over_four_bytes_is_malformed() -> None:
    with pytest.raises(MalformedPacket, match="4th byte"):
        parse_fixed_header(b"\x30\xff\xff\xff\xff\x01")
    with pytest.raises(MalformedPacket):
        codec.encode_remaining_length(268435456)


def test_incomplete_header_and_body_wait_for_more() -> None:
    data = encode(codec.Publish("a/b", b"hello", qos=1, packet_id=3))
    d = StreamDecoder()
    for i in range(len(data) - 1):
        assert d.feed(data[i : i + 1]) == []
    assert d.feed(data[-1:]) == [codec.Publish("a/b", b"hello", qos=1, packet_id=3)]


def test_stream_decoder_refuses_oversized_packet_from_header_alone() -> None:
    d = StreamDecoder(max_packet_size=1000)
    with pytest.raises(MalformedPacket, match="over the limit"):
        d.feed(b"\x30\x80\x80\x04")  # claims 65536 bytes; no body sent


@pytest.mark.parametrize(
    ("first", "body"),
    [
        (0x11, encode(codec.Connect(client_id="x"))[2:]),  # CONNECT flags must be 0
        (0x60, b"\x00\x01"),  # PUBREL flags must be 0010
        (0x80, encode(codec.Subscribe(1, [("a", 0)]))[2:]),  # SUBSCRIBE flags must be 0010
        (0xA0, encode(codec.Unsubscribe(1, ["a"]))[2:]),
        (0xC1, b""),
        (0xE2, b""),
        (0x00, b""),  # type 0 reserved
        (0xF0, b""),  # type 15 reserved
        (0x36, b"\x00\x01a\x00\x01"),  # PUBLISH QoS 3
    ],
)
def test_reserved_flag_bits_and_types_are_malformed(first: int, body: bytes) -> None:
    with pytest.raises(MalformedPacket):
        decode_body(first, body)


@pytest.mark.parametrize(
    ("first", "body", "rule"),
    [
        (0x30, b"\x00\x03a\x00b", r"U\+0000"),
        (0x30, b"\x00\x02\xc3\x28", "UTF-8"),
        (0x30, b"\x00\x03\xed\xa0\x80", "UTF-8"),  # an encoded surrogate
        (0x30, b"\x00\x03a/+", "wildcard"),
        (0x30, b"\x00\x03a/#", "wildcard"),
        (0x30, b"\x00\x00", "empty"),
        (0x32, b"\x00\x01a\x00\x00", "identifier"),  # QoS 1 with packet id 0
        (0x32, b"\x00\x01a\x00", "truncated"),
        (0x40, b"\x00\x01\x00", "left over"),
        (0x40, b"\x00", "truncated"),
        (0x82, b"\x00\x01", "no topic filter"),
        (0x82, b"\x00\x01\x00\x01a\x04", "reserved"),
        (0x82, b"\x00\x01\x00\x01a\x03", "not valid"),
        (0xA2, b"\x00\x01", "no topic filter"),
        (0xC0, b"\x00", "left over"),
    ],
)
def test_malformed_bodies_name_the_rule(first: int, body: bytes, rule: str) -> None:
    with pytest.raises(MalformedPacket, match=rule):
        decode_body(first, body)


def _connect_body(flags: int, payload: bytes = b"\x00\x01c") -> bytes:
    return b"\x00\x04MQTT\x04" + bytes((flags,)) + b"\x00\x3c" + payload


@pytest.mark.parametrize(
    ("flags", "payload", "rule"),
    [
        (0x03, b"\x00\x01c", "reserved bit 0"),
        (0x18, b"\x00\x01c", "QoS 3|will"),  # will QoS 3 without will flag
        (0x20, b"\x00\x01c", "without the will flag"),
        (0x40, b"\x00\x01c\x00\x01p", "without the user name"),
        (0x02, b"\x00\x05c", "truncated"),
        (0x04, b"\x00\x01c\x00\x01+\x00\x00", "wildcard"),
    ],
)
def test_connect_flag_rules(flags: int, payload: bytes, rule: str) -> None:
    with pytest.raises(MalformedPacket, match=rule):
        decode_body(0x10, _connect_body(flags, payload))


def test_connect_wrong_protocol_name_and_level() -> None:
    with pytest.raises(MalformedPacket, match="protocol name"):
        decode_body(0x10, b"\x00\x06MQIsdq\x03\x02\x00\x3c\x00\x01c")
    old = decode_body(0x10, b"\x00\x06MQIsdp\x03\x02\x00\x3c\x00\x01c")  # MQTT 3.1
    assert isinstance(old, codec.Connect) and old.protocol_level == 3 and old.client_id == "c" and old.clean_session
    c = decode_body(0x10, b"\x00\x04MQTT\x05\x02\x00\x3c\x00\x00\x00")
    assert isinstance(c, codec.Connect) and c.protocol_level == 5


def test_malformed_is_a_ferhal_protocol_error() -> None:
    assert issubclass(MalformedPacket, ProtocolError)


def test_encoder_refuses_what_a_sender_must_not_send() -> None:
    with pytest.raises(MalformedPacket):
        encode(codec.Publish("a/#", b""))
    with pytest.raises(MalformedPacket):
        encode(codec.Publish("a", b"", qos=1, packet_id=None))
    with pytest.raises(MalformedPacket):
        codec.encode_string("a\x00b")
    with pytest.raises(MalformedPacket):
        codec.encode_string("x" * 65536)


@settings(max_examples=1500, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_stream_decoder_raises_only_malformed(data: bytes) -> None:
    d = StreamDecoder(max_packet_size=4096)
    try:
        packets = d.feed(data)
    except MalformedPacket:
        return
    for p in packets:  # whatever decodes must re-encode to a packet that decodes the same
        assert _decode_one(encode(p)) == p


@settings(max_examples=1500, deadline=None)
@given(st.integers(0, 255), st.binary(max_size=200))
def test_fuzz_every_first_byte(first: int, body: bytes) -> None:
    try:
        decode_body(first, body)
    except MalformedPacket:
        pass


_topic = st.text(st.characters(blacklist_characters="+#\x00", blacklist_categories=("Cs",)), min_size=1, max_size=40)


@settings(max_examples=300, deadline=None)
@given(_topic, st.binary(max_size=1000), st.integers(0, 2), st.booleans(), st.integers(1, 65535))
def test_publish_round_trip_property(topic: str, payload: bytes, qos: int, retain: bool, pid: int) -> None:
    p = codec.Publish(topic, payload, qos=qos, retain=retain, dup=bool(qos) and retain, packet_id=pid if qos else None)
    assert _decode_one(encode(p)) == p


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(ALL_PACKETS), min_size=1, max_size=8), st.integers(1, 7))
def test_stream_split_anywhere(packets: list[codec.Packet], chunk: int) -> None:
    data = b"".join(encode(p) for p in packets)
    d = StreamDecoder()
    out: list[codec.Packet] = []
    for i in range(0, len(data), chunk):
        out += d.feed(data[i : i + chunk])
    assert out == packets
