"""The MQTT codec against literal bytes and limits from the MQTT 3.1.1 standard (and the README's limits): the
boundaries, flags and defaults a round-trip test cannot pin, since encoder and decoder could share one mistake."""

from __future__ import annotations

import pytest

from ferhal.broker import codec
from ferhal.broker.codec import MalformedPacket, StreamDecoder, decode_body, encode, parse_fixed_header


def _one(data: bytes) -> codec.Packet:
    d = StreamDecoder()
    out = d.feed(data)
    assert len(out) == 1 and d.buffered == 0
    return out[0]


# --------------------------------------------------------------------------- constants of the standard


def test_packet_type_numbers_table_2_1() -> None:
    assert [(t.name, t.value) for t in codec.PacketType] == [
        ("CONNECT", 1), ("CONNACK", 2), ("PUBLISH", 3), ("PUBACK", 4), ("PUBREC", 5), ("PUBREL", 6),
        ("PUBCOMP", 7), ("SUBSCRIBE", 8), ("SUBACK", 9), ("UNSUBSCRIBE", 10), ("UNSUBACK", 11), ("PINGREQ", 12),
        ("PINGRESP", 13), ("DISCONNECT", 14)]


def test_connack_return_codes_table_3_1() -> None:
    assert [(c.name, c.value) for c in codec.ConnackCode] == [
        ("ACCEPTED", 0), ("BAD_PROTOCOL_VERSION", 1), ("IDENTIFIER_REJECTED", 2), ("SERVER_UNAVAILABLE", 3),
        ("BAD_USERNAME_PASSWORD", 4), ("NOT_AUTHORIZED", 5)]
    assert codec.SUBACK_FAILURE == 0x80
    assert codec.MAX_REMAINING_LENGTH == 268435455
    assert (codec.PROTOCOL_NAME, codec.PROTOCOL_LEVEL, codec.PROTOCOLS) == ("MQTT", 4, {"MQTT": 4, "MQIsdp": 3})


def test_packet_defaults() -> None:
    """A Connect built bare is MQTT 3.1.1 (level 4), clean session, keep alive 0, no will, no credentials."""
    c = codec.Connect()
    assert (c.client_id, c.clean_session, c.keep_alive, c.will_topic, c.will_payload, c.will_qos, c.will_retain,
            c.username, c.password, c.protocol_name, c.protocol_level) == (
        "", True, 0, None, b"", 0, False, None, None, "MQTT", 4)
    assert encode(c) == b"\x10\x0c\x00\x04MQTT\x04\x02\x00\x00\x00\x00"
    p = codec.Publish("t")
    assert (p.payload, p.qos, p.retain, p.dup, p.packet_id) == (b"", 0, False, False, None)
    assert encode(codec.Connack()) == b"\x20\x02\x00\x00"
    # README: max_packet_size = 24069640: a raw 8,000,000-pixel frame (3 bytes a pixel + 4096, docs/PROTOCOL.md §4)
    # on a 65,535-byte topic with its 2-byte length, a packet id and a 5-byte fixed header
    assert StreamDecoder().max_packet_size == 24069640 == 3 * 8_000_000 + 4096 + 65535 + 2 + 2 + 5


# --------------------------------------------------------------------------- literal encodings


@pytest.mark.parametrize(
    ("packet", "data"),
    [
        (codec.Connack(return_code=5, session_present=True), b"\x20\x02\x01\x05"),
        (codec.Publish("a/b", b"hi"), b"\x30\x07\x00\x03a/bhi"),
        (codec.Publish("a/b", b"hi", qos=1, packet_id=10), b"\x32\x09\x00\x03a/b\x00\x0ahi"),
        (codec.Publish("a/b", b"hi", qos=2, retain=True, dup=True, packet_id=0x1234),
         b"\x3d\x09\x00\x03a/b\x12\x34hi"),
        (codec.Publish("a", b"", retain=True), b"\x31\x03\x00\x01a"),
        (codec.Puback(0x0102), b"\x40\x02\x01\x02"),
        (codec.Pubrec(0x0102), b"\x50\x02\x01\x02"),
        (codec.Pubrel(0x0102), b"\x62\x02\x01\x02"),
        (codec.Pubcomp(0x0102), b"\x70\x02\x01\x02"),
        (codec.Subscribe(1, [("a/+", 1), ("#", 2)]), b"\x82\x0c\x00\x01\x00\x03a/+\x01\x00\x01#\x02"),
        (codec.Suback(1, [0, 1, 2, 0x80]), b"\x90\x06\x00\x01\x00\x01\x02\x80"),
        (codec.Unsubscribe(2, ["a/+", "b"]), b"\xa2\x0a\x00\x02\x00\x03a/+\x00\x01b"),
        (codec.Unsuback(2), b"\xb0\x02\x00\x02"),
        (codec.Pingreq(), b"\xc0\x00"),
        (codec.Pingresp(), b"\xd0\x00"),
        (codec.Disconnect(), b"\xe0\x00"),
        # spec 3.1 example flags: user name, password, will retain, will QoS 1, will, clean session = 0xee
        (codec.Connect(client_id="id", clean_session=True, keep_alive=10, will_topic="w", will_payload=b"bye",
                       will_qos=1, will_retain=True, username="u", password=b"pw"),
         b"\x10\x1d\x00\x04MQTT\x04\xee\x00\x0a\x00\x02id\x00\x01w\x00\x03bye\x00\x01u\x00\x02pw"),
        (codec.Connect(client_id="id", clean_session=False, will_topic="w", will_qos=2),
         b"\x10\x13\x00\x04MQTT\x04\x14\x00\x00\x00\x02id\x00\x01w\x00\x00"),
        (codec.Connect(client_id="id", clean_session=False, username="u"),
         b"\x10\x11\x00\x04MQTT\x04\x80\x00\x00\x00\x02id\x00\x01u"),
    ],
    ids=lambda v: type(v).__name__ if not isinstance(v, bytes) else "",
)
def test_literal_encoding_both_ways(packet: codec.Packet, data: bytes) -> None:
    assert encode(packet) == data
    assert _one(data) == packet


def test_decoded_flags_are_read_from_their_own_bits() -> None:
    """PUBLISH bits: 3 DUP, 2-1 QoS, 0 RETAIN (spec 3.3.1); each alone."""
    body = b"\x00\x01a\x00\x07x"
    assert decode_body(0x3A, body) == codec.Publish("a", b"x", qos=1, dup=True, packet_id=7)
    assert decode_body(0x34, body) == codec.Publish("a", b"x", qos=2, packet_id=7)
    assert decode_body(0x31, b"\x00\x01ax") == codec.Publish("a", b"x", retain=True)
    assert decode_body(0x38, b"\x00\x01ax") == codec.Publish("a", b"x", dup=True)  # decoded as sent


def test_connect_flags_decoded_bit_by_bit() -> None:
    """Connect flags (spec 3.1.2.3): 7 user, 6 password, 5 will retain, 4-3 will QoS, 2 will, 1 clean, 0 reserved."""
    def body(flags: int, payload: bytes) -> bytes:
        return b"\x00\x04MQTT\x04" + bytes((flags,)) + b"\x01\x02" + payload

    c = decode_body(0x10, body(0x00, b"\x00\x01c"))
    assert isinstance(c, codec.Connect)
    assert (c.clean_session, c.keep_alive, c.will_topic, c.username, c.password) == (False, 0x0102, None, None, None)
    c = decode_body(0x10, body(0x2C, b"\x00\x01c\x00\x01w\x00\x02hi"))  # will, QoS 1, retain
    assert isinstance(c, codec.Connect)
    assert (c.will_topic, c.will_payload, c.will_qos, c.will_retain, c.clean_session) == ("w", b"hi", 1, True, False)
    c = decode_body(0x10, body(0x14, b"\x00\x01c\x00\x01w\x00\x00"))  # will QoS 2, not retained
    assert isinstance(c, codec.Connect) and (c.will_qos, c.will_retain) == (2, False)
    c = decode_body(0x10, body(0xC2, b"\x00\x01c\x00\x01u\x00\x01p"))
    assert isinstance(c, codec.Connect) and (c.username, c.password, c.clean_session) == ("u", b"p", True)
    c = decode_body(0x10, body(0x80, b"\x00\x01c\x00\x01u"))
    assert isinstance(c, codec.Connect) and (c.username, c.password) == ("u", None)


@pytest.mark.parametrize(
    ("flags", "payload", "rule"),
    [
        (0x08, b"\x00\x01c", "without the will flag"),  # will QoS 1 alone (MQTT-3.1.2-13)
        (0x1C, b"\x00\x01c\x00\x01w\x00\x00", "QoS: 3"),  # will QoS 3 with the will flag (MQTT-3.1.2-14)
        (0x04, b"\x00\x01c\x00\x00\x00\x00", "will topic: empty"),
        (0x04, b"\x00\x01c\x00\x01#\x00\x00", "wildcard"),
        (0x02, b"\x00\x01cX", "left over"),
        (0x80, b"\x00\x01c", "truncated"),
    ],
)
def test_more_connect_rules(flags: int, payload: bytes, rule: str) -> None:
    with pytest.raises(MalformedPacket, match=rule):
        decode_body(0x10, b"\x00\x04MQTT\x04" + bytes((flags,)) + b"\x00\x3c" + payload)


def test_mqtt31_reserved_bit_is_not_an_error_but_in_311_it_is() -> None:
    old = decode_body(0x10, b"\x00\x06MQIsdp\x03\x03\x00\x3c\x00\x01c")
    assert isinstance(old, codec.Connect) and old.protocol_level == 3 and old.clean_session is True
    with pytest.raises(MalformedPacket, match="reserved bit 0"):
        decode_body(0x10, b"\x00\x04MQTT\x04\x03\x00\x3c\x00\x01c")


def test_mqtt31_bit_0_is_no_flag_at_all() -> None:
    """MQTT 3.1 leaves connect-flags bit 0 unused: it must not read as clean session, will, retain or credentials."""
    c = decode_body(0x10, b"\x00\x06MQIsdp\x03\x01\x00\x3c\x00\x01c")
    assert c == codec.Connect(client_id="c", clean_session=False, keep_alive=60, protocol_name="MQIsdp",
                              protocol_level=3)
    assert (c.will_topic, c.will_qos, c.will_retain, c.username, c.password) == (None, 0, False, None, None)


def test_a_wrong_level_returns_the_name_and_level_only() -> None:
    """The caller answers CONNACK 0x01 (spec 3.1.2.2); the rest, whatever it holds, is not parsed."""
    c = decode_body(0x10, b"\x00\x04MQTT\x03\xff\xff")
    assert isinstance(c, codec.Connect)
    assert (c.protocol_name, c.protocol_level, c.client_id, c.username, c.will_topic) == ("MQTT", 3, "", None, None)
    c = decode_body(0x10, b"\x00\x06MQIsdp\x04\x02\x00\x3c\x00\x01c")
    assert isinstance(c, codec.Connect) and (c.protocol_name, c.protocol_level, c.client_id) == ("MQIsdp", 4, "")


@pytest.mark.parametrize(
    ("first", "body", "rule"),
    [
        (0x20, b"\x02\x00", "reserved"),  # CONNACK acknowledge flags bits 7-1
        (0x20, b"\x80\x00", "reserved"),
        (0x20, b"\x00", "truncated"),
        (0x90, b"\x00\x01", "no return codes"),
        (0x90, b"\x00\x01\x03", "not 0, 1, 2 or 0x80"),
        (0x90, b"\x00\x01\x81", "not 0, 1, 2 or 0x80"),
        (0x90, b"\x00\x00\x00", "0 is not allowed"),
        (0xA2, b"\x00\x01\x00\x00", "empty"),
        (0xA2, b"\x00\x00\x00\x01a", "0 is not allowed"),
        (0x82, b"\x00\x01\x00\x00\x00", "empty"),
        (0x82, b"\x00\x01\x00\x01a", "truncated"),
        (0x82, b"\x00\x01\x00\x01a\x80", "reserved"),
        (0x40, b"\x00\x00", "0 is not allowed"),
        (0x50, b"\x00\x00", "0 is not allowed"),
        (0x62, b"\x00\x00", "0 is not allowed"),
        (0x70, b"\x00\x00", "0 is not allowed"),
        (0xB0, b"\x00\x00", "0 is not allowed"),
        (0x62, b"\x00\x01\x00", "left over"),
        (0xE0, b"\x00", "left over"),
        (0xD0, b"\x00", "left over"),
        (0x34, b"\x00\x01a\x00\x00", "0 is not allowed"),
        (0x30, b"\x00\x05ab", "truncated"),
    ],
)
def test_more_malformed_bodies(first: int, body: bytes, rule: str) -> None:
    with pytest.raises(MalformedPacket, match=rule):
        decode_body(first, body)


def test_valid_edge_bodies() -> None:
    assert decode_body(0x90, b"\x00\x01\x80") == codec.Suback(1, [0x80])
    assert decode_body(0x90, b"\xff\xff\x00\x01\x02") == codec.Suback(65535, [0, 1, 2])
    assert decode_body(0x20, b"\x01\x00") == codec.Connack(0, True)
    assert decode_body(0x82, b"\x00\x07\x00\x01a\x00\x00\x01b\x01\x00\x01c\x02") == codec.Subscribe(
        7, [("a", 0), ("b", 1), ("c", 2)])
    assert decode_body(0xA2, b"\x01\x00\x00\x01a\x00\x01b") == codec.Unsubscribe(256, ["a", "b"])
    assert decode_body(0x32, b"\x00\x01a\xff\xfe") == codec.Publish("a", b"", qos=1, packet_id=65534)


# --------------------------------------------------------------------------- size limits


def test_strings_of_exactly_65535_bytes_are_allowed() -> None:
    """Spec 1.5.3: a UTF-8 string is prefixed by a two-byte length, so 65535 bytes is the longest."""
    assert codec.encode_string("x" * 65535)[:3] == b"\xff\xffx"
    assert codec.encode_string("") == b"\x00\x00"
    with pytest.raises(MalformedPacket, match="65536 bytes is over 65535"):
        codec.encode_string("x" * 65536)
    c = codec.Connect(client_id="c", will_topic="w", will_payload=b"p" * 65535, username="u", password=b"q" * 65535)
    assert _one(encode(c)) == c
    with pytest.raises(MalformedPacket, match="will message: 65536 bytes"):
        encode(codec.Connect(client_id="c", will_topic="w", will_payload=b"p" * 65536))
    with pytest.raises(MalformedPacket, match="password: 65536 bytes"):
        encode(codec.Connect(client_id="c", username="u", password=b"p" * 65536))


def test_remaining_length_refuses_negative_and_over_max() -> None:
    with pytest.raises(MalformedPacket, match="outside 0..268435455"):
        codec.encode_remaining_length(-1)
    assert codec.encode_remaining_length(268435455) == b"\xff\xff\xff\x7f"
    assert codec.encode_remaining_length(300) == b"\xac\x02"  # 300 = 44 + 2 * 128


def test_parse_fixed_header_at_an_offset() -> None:
    buf = b"\xc0\x00\x30\xac\x02"
    assert parse_fixed_header(buf, 0) == (0xC0, 0, 2)
    assert parse_fixed_header(buf, 2) == (0x30, 300, 3)
    assert parse_fixed_header(buf, 4) is None  # one byte: a header needs two
    assert parse_fixed_header(buf, 5) is None
    assert parse_fixed_header(b"\x30\x80", 0) is None  # the length continues past the end
    assert parse_fixed_header(b"\x30", 0) is None


def test_a_packet_of_exactly_max_packet_size_passes_one_byte_more_is_refused() -> None:
    data = encode(codec.Publish("a", b"xyz"))  # 1 + 1 + 3 + 3 = 8 bytes
    assert len(data) == 8
    assert StreamDecoder(max_packet_size=8).feed(data) == [codec.Publish("a", b"xyz")]
    with pytest.raises(MalformedPacket, match="packet size: 8 bytes is over the limit 7"):
        StreamDecoder(max_packet_size=7).feed(data)


def test_the_default_limit_is_a_whole_default_frame_from_the_header_alone() -> None:
    """README: max_packet_size = 24069640, refused from the fixed header before the body is buffered."""
    ok = StreamDecoder()
    assert ok.feed(b"\x30\x83\x8c\xbd\x0b") == []  # 5 + 24069635 = 24069640 bytes: waits for the body
    assert ok.buffered == 5
    with pytest.raises(MalformedPacket, match="24069641 bytes is over the limit 24069640"):
        StreamDecoder().feed(b"\x30\x84\x8c\xbd\x0b")


def test_stream_decoder_keeps_only_the_unfinished_tail() -> None:
    d = StreamDecoder()
    ping = encode(codec.Pingreq())
    pub = encode(codec.Publish("a/b", b"hello", qos=1, packet_id=3))
    assert d.feed(ping + ping + pub[:4]) == [codec.Pingreq(), codec.Pingreq()]
    assert d.buffered == 4
    assert d.feed(pub[4:] + ping[:1]) == [codec.Publish("a/b", b"hello", qos=1, packet_id=3)]
    assert d.buffered == 1
    assert d.feed(ping[1:]) == [codec.Pingreq()] and d.buffered == 0


# --------------------------------------------------------------------------- what a sender must not send


def test_encoder_refusals_name_the_field() -> None:
    with pytest.raises(MalformedPacket, match="QoS: 3 is not 0, 1 or 2"):
        encode(codec.Publish("a", b"", qos=3, packet_id=1))
    with pytest.raises(MalformedPacket, match="empty or has a wildcard"):
        encode(codec.Publish("", b""))
    with pytest.raises(MalformedPacket, match="empty or has a wildcard"):
        encode(codec.Publish("a/+", b""))
    with pytest.raises(MalformedPacket, match="required at QoS 2"):
        encode(codec.Publish("a", b"", qos=2, packet_id=0))
    with pytest.raises(MalformedPacket, match="SUBSCRIBE: no topic filter"):
        encode(codec.Subscribe(1, []))
    with pytest.raises(MalformedPacket, match="UNSUBSCRIBE: no topic filter"):
        encode(codec.Unsubscribe(1, []))
    with pytest.raises(MalformedPacket, match="str is not an MQTT packet"):
        encode("PINGREQ")  # type: ignore[arg-type]
    with pytest.raises(MalformedPacket, match=r"U\+0000"):
        codec.check_utf8(b"a\x00", "x")
    assert codec.check_utf8("ü".encode(), "x") == "ü"


@pytest.mark.parametrize(
    "packet",
    [codec.Connect(), codec.Connack(), codec.Publish("a"), codec.Puback(1), codec.Pubrec(1), codec.Pubrel(1),
     codec.Pubcomp(1), codec.Subscribe(1), codec.Suback(1), codec.Unsubscribe(1), codec.Unsuback(1), codec.Pingreq(),
     codec.Pingresp(), codec.Disconnect()],
    ids=lambda p: type(p).__name__,
)
def test_packets_take_no_stray_attributes(packet: codec.Packet) -> None:
    """The packet classes are slotted (one object per packet on the broker's hot path): a misspelt field errs."""
    with pytest.raises(AttributeError):
        packet.paket_id = 1  # type: ignore[union-attr]
