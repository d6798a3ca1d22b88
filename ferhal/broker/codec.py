"""MQTT 3.1.1 packet codec: pure bytes <-> packet objects, no I/O, strict per the OASIS standard.

Every malformed input raises :class:`MalformedPacket` (a :class:`ferhal.ProtocolError`) whose text
names the field, the value and the rule, so the broker can log it and close that one connection.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum

from ferhal.protocol.errors import ProtocolError
from ferhal.protocol.limits import max_frame_bytes

MAX_REMAINING_LENGTH = 268_435_455  # 4 bytes of 7 bits (spec 2.2.3)
PROTOCOL_NAME = "MQTT"
PROTOCOL_LEVEL = 4
# Protocol name -> the level it is spoken at: MQTT 3.1.1, and MQTT 3.1 ("MQIsdp", level 3).
PROTOCOLS = {"MQTT": 4, "MQIsdp": 3}
#: the default packet limit: the largest PUBLISH the default pixel budget needs, a raw frame
#: (docs/PROTOCOL.md §4) on a topic of up to 65,535 bytes, its length, a packet id and a 5-byte fixed header
DEFAULT_MAX_PACKET = max_frame_bytes() + 5 + 2 + 65_535 + 2


class MalformedPacket(ProtocolError):
    """A packet breaks MQTT 3.1.1; the connection it came from must be closed."""


class PacketType(IntEnum):
    """MQTT control packet types (fixed header bits 7-4)."""

    CONNECT = 1
    CONNACK = 2
    PUBLISH = 3
    PUBACK = 4
    PUBREC = 5
    PUBREL = 6
    PUBCOMP = 7
    SUBSCRIBE = 8
    SUBACK = 9
    UNSUBSCRIBE = 10
    UNSUBACK = 11
    PINGREQ = 12
    PINGRESP = 13
    DISCONNECT = 14


class ConnackCode(IntEnum):
    """CONNACK return codes (spec 3.2.2.3)."""

    ACCEPTED = 0
    BAD_PROTOCOL_VERSION = 1
    IDENTIFIER_REJECTED = 2
    SERVER_UNAVAILABLE = 3
    BAD_USERNAME_PASSWORD = 4
    NOT_AUTHORIZED = 5


SUBACK_FAILURE = 0x80

# Required fixed-header flag bits for every type except PUBLISH (spec 2.2.2, table 2.2).
_FIXED_FLAGS = {t: 0 for t in PacketType}
_FIXED_FLAGS[PacketType.PUBREL] = 2
_FIXED_FLAGS[PacketType.SUBSCRIBE] = 2
_FIXED_FLAGS[PacketType.UNSUBSCRIBE] = 2


@dataclass(slots=True)
class Connect:
    """CONNECT: the first packet of every connection."""

    client_id: str = ""
    clean_session: bool = True
    keep_alive: int = 0
    will_topic: str | None = None
    will_payload: bytes = b""
    will_qos: int = 0
    will_retain: bool = False
    username: str | None = None
    password: bytes | None = None
    protocol_name: str = PROTOCOL_NAME
    protocol_level: int = PROTOCOL_LEVEL


@dataclass(slots=True)
class Connack:
    """CONNACK: the server's answer to CONNECT."""

    return_code: int = 0
    session_present: bool = False


@dataclass(slots=True)
class Publish:
    """PUBLISH: an application message (packet_id is None at QoS 0)."""

    topic: str
    payload: bytes = b""
    qos: int = 0
    retain: bool = False
    dup: bool = False
    packet_id: int | None = None


@dataclass(slots=True)
class Puback:
    """PUBACK: QoS 1 acknowledgement."""

    packet_id: int


@dataclass(slots=True)
class Pubrec:
    """PUBREC: QoS 2, part 1."""

    packet_id: int


@dataclass(slots=True)
class Pubrel:
    """PUBREL: QoS 2, part 2."""

    packet_id: int


@dataclass(slots=True)
class Pubcomp:
    """PUBCOMP: QoS 2, part 3."""

    packet_id: int


@dataclass(slots=True)
class Subscribe:
    """SUBSCRIBE: one or more (topic filter, requested QoS) pairs."""

    packet_id: int
    topics: list[tuple[str, int]] = field(default_factory=list)


@dataclass(slots=True)
class Suback:
    """SUBACK: one return code per requested filter (0, 1, 2 or 0x80)."""

    packet_id: int
    return_codes: list[int] = field(default_factory=list)


@dataclass(slots=True)
class Unsubscribe:
    """UNSUBSCRIBE: one or more topic filters."""

    packet_id: int
    topics: list[str] = field(default_factory=list)


@dataclass(slots=True)
class Unsuback:
    """UNSUBACK: acknowledges an UNSUBSCRIBE."""

    packet_id: int


@dataclass(slots=True)
class Pingreq:
    """PINGREQ: keep-alive probe from the client."""


@dataclass(slots=True)
class Pingresp:
    """PINGRESP: the server's answer to PINGREQ."""


@dataclass(slots=True)
class Disconnect:
    """DISCONNECT: the client's clean goodbye (no will is published)."""


Packet = (
    Connect
    | Connack
    | Publish
    | Puback
    | Pubrec
    | Pubrel
    | Pubcomp
    | Subscribe
    | Suback
    | Unsubscribe
    | Unsuback
    | Pingreq
    | Pingresp
    | Disconnect
)


# ---------------------------------------------------------------------------------------------------
# primitives


def encode_remaining_length(n: int) -> bytes:
    """Encode the variable-length Remaining Length (1 to 4 bytes)."""
    if not 0 <= n <= MAX_REMAINING_LENGTH:
        raise MalformedPacket(f"remaining length {n} is outside 0..{MAX_REMAINING_LENGTH}")
    if n < 128:
        return bytes((n,))
    out = bytearray()
    while True:
        byte = n & 0x7F
        n >>= 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def parse_fixed_header(buf: bytes | bytearray | memoryview, offset: int = 0) -> tuple[int, int, int] | None:
    """Return (first byte, remaining length, header size) at ``offset``, or None if incomplete.

    Raises MalformedPacket when the length field runs past 4 bytes (spec 2.2.3).
    """
    end = len(buf)
    if offset + 1 >= end:
        return None
    first = buf[offset]
    multiplier = 1
    value = 0
    pos = offset + 1
    for _ in range(4):
        if pos >= end:
            return None
        byte = buf[pos]
        pos += 1
        value += (byte & 0x7F) * multiplier
        if not byte & 0x80:
            return first, value, pos - offset
        multiplier <<= 7
    raise MalformedPacket("remaining length: continuation bit set on the 4th byte (max 4 bytes, spec 2.2.3)")


def check_utf8(raw: bytes, what: str) -> str:
    """Decode an MQTT UTF-8 string: well-formed, no U+0000 (spec 1.5.3)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MalformedPacket(f"{what}: {raw[:32]!r} is not well-formed UTF-8 (spec 1.5.3)") from exc
    if "\x00" in text:
        raise MalformedPacket(f"{what}: {text[:32]!r} contains U+0000 (spec MQTT-1.5.3-2)")
    return text


def encode_string(text: str, what: str = "string") -> bytes:
    """Encode a length-prefixed UTF-8 string (at most 65535 bytes, no U+0000)."""
    raw = text.encode("utf-8")
    if len(raw) > 0xFFFF:
        raise MalformedPacket(f"{what}: {len(raw)} bytes is over 65535 (spec 1.5.3)")
    if "\x00" in text:
        raise MalformedPacket(f"{what}: {text[:32]!r} contains U+0000 (spec MQTT-1.5.3-2)")
    return struct.pack("!H", len(raw)) + raw


def _encode_bytes(raw: bytes, what: str) -> bytes:
    if len(raw) > 0xFFFF:
        raise MalformedPacket(f"{what}: {len(raw)} bytes is over 65535 (spec 1.5.3)")
    return struct.pack("!H", len(raw)) + raw


class _Reader:
    """Cursor over one packet body; every read checks bounds."""

    __slots__ = ("buf", "pos", "ptype")

    def __init__(self, buf: bytes, ptype: str) -> None:
        self.buf = buf
        self.pos = 0
        self.ptype = ptype

    def remaining(self) -> int:
        return len(self.buf) - self.pos

    def _need(self, n: int, what: str) -> None:
        if self.pos + n > len(self.buf):
            raise MalformedPacket(
                f"{self.ptype} {what}: needs {n} bytes, {len(self.buf) - self.pos} left (truncated packet)"
            )

    def u8(self, what: str) -> int:
        self._need(1, what)
        v = self.buf[self.pos]
        self.pos += 1
        return v

    def u16(self, what: str) -> int:
        self._need(2, what)
        v = (self.buf[self.pos] << 8) | self.buf[self.pos + 1]
        self.pos += 2
        return v

    def binary(self, what: str) -> bytes:
        n = self.u16(what + " length")
        self._need(n, what)
        v = self.buf[self.pos : self.pos + n]
        self.pos += n
        return bytes(v)

    def string(self, what: str) -> str:
        return check_utf8(self.binary(what), f"{self.ptype} {what}")

    def rest(self) -> bytes:
        v = self.buf[self.pos :]
        self.pos = len(self.buf)
        return bytes(v)

    def end(self) -> None:
        if self.pos != len(self.buf):
            raise MalformedPacket(
                f"{self.ptype}: {len(self.buf) - self.pos} bytes left over after the last field "
                "(remaining length too long)"
            )


def _packet_id(r: _Reader) -> int:
    pid = r.u16("packet identifier")
    if pid == 0:
        raise MalformedPacket(f"{r.ptype} packet identifier: 0 is not allowed (spec 2.3.1)")
    return pid


# ---------------------------------------------------------------------------------------------------
# decoding


def decode_body(first: int, body: bytes) -> Packet:
    """Decode one packet from its first header byte and its body (exactly Remaining Length bytes)."""
    try:
        ptype = PacketType(first >> 4)
    except ValueError:
        raise MalformedPacket(f"packet type: {first >> 4} is reserved (spec 2.2.1)") from None
    flags = first & 0x0F
    if ptype is PacketType.PUBLISH:
        return _decode_publish(flags, body)
    if flags != _FIXED_FLAGS[ptype]:
        raise MalformedPacket(
            f"{ptype.name} flags: {flags:#06b} must be {_FIXED_FLAGS[ptype]:#06b} (spec 2.2.2, reserved bits)"
        )
    r = _Reader(body, ptype.name)
    packet: Packet
    if ptype is PacketType.CONNECT:
        packet = _decode_connect(r)
    elif ptype is PacketType.CONNACK:
        ack = r.u8("acknowledge flags")
        if ack & 0xFE:
            raise MalformedPacket(f"CONNACK acknowledge flags: {ack:#04x}, bits 7-1 are reserved")
        code = r.u8("return code")
        packet = Connack(return_code=code, session_present=bool(ack & 1))
    elif ptype is PacketType.PUBACK:
        packet = Puback(_packet_id(r))
    elif ptype is PacketType.PUBREC:
        packet = Pubrec(_packet_id(r))
    elif ptype is PacketType.PUBREL:
        packet = Pubrel(_packet_id(r))
    elif ptype is PacketType.PUBCOMP:
        packet = Pubcomp(_packet_id(r))
    elif ptype is PacketType.SUBSCRIBE:
        packet = _decode_subscribe(r)
    elif ptype is PacketType.SUBACK:
        pid = _packet_id(r)
        codes = list(r.rest())
        if not codes:
            raise MalformedPacket("SUBACK: no return codes")
        for c in codes:
            if c not in (0, 1, 2, SUBACK_FAILURE):
                raise MalformedPacket(f"SUBACK return code: {c:#04x} is not 0, 1, 2 or 0x80 (spec 3.9.3)")
        packet = Suback(pid, codes)
    elif ptype is PacketType.UNSUBSCRIBE:
        pid = _packet_id(r)
        topics = []
        while r.remaining():
            t = r.string("topic filter")
            if not t:
                raise MalformedPacket("UNSUBSCRIBE topic filter: empty (spec 4.7.3)")
            topics.append(t)
        if not topics:
            raise MalformedPacket("UNSUBSCRIBE: no topic filter (spec MQTT-3.10.3-2)")
        packet = Unsubscribe(pid, topics)
    elif ptype is PacketType.UNSUBACK:
        packet = Unsuback(_packet_id(r))
    elif ptype is PacketType.PINGREQ:
        packet = Pingreq()
    elif ptype is PacketType.PINGRESP:
        packet = Pingresp()
    else:
        packet = Disconnect()
    r.end()
    return packet


def _decode_publish(flags: int, body: bytes) -> Publish:
    qos = (flags >> 1) & 3
    if qos == 3:
        raise MalformedPacket("PUBLISH QoS: 3 is not a valid QoS (spec MQTT-3.3.1-4)")
    r = _Reader(body, "PUBLISH")
    topic = r.string("topic name")
    if not topic:
        raise MalformedPacket("PUBLISH topic name: empty (spec MQTT-4.7.3-1)")
    if "+" in topic or "#" in topic:
        raise MalformedPacket(f"PUBLISH topic name: {topic[:64]!r} contains a wildcard (spec MQTT-3.3.2-2)")
    pid = _packet_id(r) if qos else None
    return Publish(topic, r.rest(), qos, bool(flags & 1), bool(flags & 8), pid)


def _decode_connect(r: _Reader) -> Connect:
    name = r.string("protocol name")
    level = r.u8("protocol level")
    flags = r.u8("connect flags")
    if name not in PROTOCOLS:
        raise MalformedPacket(f"CONNECT protocol name: {name[:16]!r} is not 'MQTT' or 'MQIsdp' (spec MQTT-3.1.2-1)")
    c = Connect(protocol_name=name, protocol_level=level)
    if level != PROTOCOLS[name]:
        # The caller answers CONNACK 0x01; the rest of the packet may follow another spec.
        r.rest()
        return c
    if flags & 1 and level == PROTOCOL_LEVEL:  # MQTT 3.1 leaves bit 0 unused without a MUST
        raise MalformedPacket("CONNECT flags: reserved bit 0 is set (spec MQTT-3.1.2-3)")
    c.clean_session = bool(flags & 2)
    will = bool(flags & 4)
    c.will_qos = (flags >> 3) & 3
    c.will_retain = bool(flags & 0x20)
    has_password = bool(flags & 0x40)
    has_user = bool(flags & 0x80)
    if c.will_qos == 3:
        raise MalformedPacket("CONNECT will QoS: 3 is not valid (spec MQTT-3.1.2-14)")
    if not will and (c.will_qos or c.will_retain):
        raise MalformedPacket("CONNECT will QoS/retain: set without the will flag (spec MQTT-3.1.2-11/13/15)")
    if has_password and not has_user:
        raise MalformedPacket("CONNECT password flag: set without the user name flag (spec MQTT-3.1.2-22)")
    c.keep_alive = r.u16("keep alive")
    c.client_id = r.string("client identifier")
    if will:
        c.will_topic = r.string("will topic")
        if not c.will_topic:
            raise MalformedPacket("CONNECT will topic: empty (spec MQTT-4.7.3-1)")
        if "+" in c.will_topic or "#" in c.will_topic:
            raise MalformedPacket(f"CONNECT will topic: {c.will_topic[:64]!r} contains a wildcard")
        c.will_payload = r.binary("will message")
    if has_user:
        c.username = r.string("user name")
    if has_password:
        c.password = r.binary("password")
    r.end()
    return c


def _decode_subscribe(r: _Reader) -> Subscribe:
    pid = _packet_id(r)
    topics = []
    while r.remaining():
        t = r.string("topic filter")
        if not t:
            raise MalformedPacket("SUBSCRIBE topic filter: empty (spec 4.7.3)")
        q = r.u8("requested QoS")
        if q & 0xFC:
            raise MalformedPacket(f"SUBSCRIBE requested QoS: byte {q:#04x}, bits 7-2 reserved (spec MQTT-3-8.3-4)")
        if q == 3:
            raise MalformedPacket("SUBSCRIBE requested QoS: 3 is not valid (spec MQTT-3-8.3-4)")
        topics.append((t, q))
    if not topics:
        raise MalformedPacket("SUBSCRIBE: no topic filter (spec MQTT-3.8.3-3)")
    return Subscribe(pid, topics)


class StreamDecoder:
    """Split a byte stream into packets; refuses a packet over ``max_packet_size`` before buffering it."""

    def __init__(self, max_packet_size: int | None = None) -> None:
        max_packet_size = DEFAULT_MAX_PACKET if max_packet_size is None else max_packet_size
        self.max_packet_size = max_packet_size
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Packet]:
        """Add bytes; return every complete packet (MalformedPacket on the first bad one)."""
        self._buf += data
        out: list[Packet] = []
        buf = self._buf
        pos = 0
        try:
            while True:
                hdr = parse_fixed_header(buf, pos)
                if hdr is None:
                    break
                first, length, hlen = hdr
                if hlen + length > self.max_packet_size:
                    raise MalformedPacket(
                        f"packet size: {hlen + length} bytes is over the limit {self.max_packet_size}"
                    )
                if pos + hlen + length > len(buf):
                    break
                body = bytes(buf[pos + hlen : pos + hlen + length])
                pos += hlen + length
                out.append(decode_body(first, body))
        finally:
            del buf[:pos]
        return out

    @property
    def buffered(self) -> int:
        """Bytes held for a packet not yet complete."""
        return len(self._buf)


# ---------------------------------------------------------------------------------------------------
# encoding


def _frame(first: int, body: bytes) -> bytes:
    return bytes((first,)) + encode_remaining_length(len(body)) + body


def encode_publish(topic: bytes, payload: bytes, qos: int, retain: bool, dup: bool, packet_id: int | None) -> bytes:
    """Encode PUBLISH from a pre-encoded length-prefixed topic (the broker's hot path)."""
    first = 0x30 | (qos << 1) | (1 if retain else 0) | (8 if dup else 0)
    if qos:
        if not packet_id:
            raise MalformedPacket(f"PUBLISH packet identifier: {packet_id!r} is required at QoS {qos}")
        body_len = len(topic) + 2 + len(payload)
        return b"".join(
            (bytes((first,)), encode_remaining_length(body_len), topic, struct.pack("!H", packet_id), payload)
        )
    return b"".join((bytes((first,)), encode_remaining_length(len(topic) + len(payload)), topic, payload))


def encode(packet: Packet) -> bytes:
    """Encode any packet to bytes (validating what the spec requires of a sender)."""
    if isinstance(packet, Publish):
        if packet.qos not in (0, 1, 2):
            raise MalformedPacket(f"PUBLISH QoS: {packet.qos} is not 0, 1 or 2")
        if not packet.topic or "+" in packet.topic or "#" in packet.topic:
            raise MalformedPacket(f"PUBLISH topic name: {packet.topic!r} is empty or has a wildcard")
        return encode_publish(
            encode_string(packet.topic, "topic name"),
            packet.payload,
            packet.qos,
            packet.retain,
            packet.dup,
            packet.packet_id,
        )
    if isinstance(packet, Puback):
        return b"\x40\x02" + struct.pack("!H", packet.packet_id)
    if isinstance(packet, Pubrec):
        return b"\x50\x02" + struct.pack("!H", packet.packet_id)
    if isinstance(packet, Pubrel):
        return b"\x62\x02" + struct.pack("!H", packet.packet_id)
    if isinstance(packet, Pubcomp):
        return b"\x70\x02" + struct.pack("!H", packet.packet_id)
    if isinstance(packet, Connack):
        return bytes((0x20, 2, 1 if packet.session_present else 0, packet.return_code))
    if isinstance(packet, Suback):
        return _frame(0x90, struct.pack("!H", packet.packet_id) + bytes(packet.return_codes))
    if isinstance(packet, Unsuback):
        return b"\xb0\x02" + struct.pack("!H", packet.packet_id)
    if isinstance(packet, Pingreq):
        return b"\xc0\x00"
    if isinstance(packet, Pingresp):
        return b"\xd0\x00"
    if isinstance(packet, Disconnect):
        return b"\xe0\x00"
    if isinstance(packet, Subscribe):
        if not packet.topics:
            raise MalformedPacket("SUBSCRIBE: no topic filter")
        body = struct.pack("!H", packet.packet_id) + b"".join(
            encode_string(t, "topic filter") + bytes((q,)) for t, q in packet.topics
        )
        return _frame(0x82, body)
    if isinstance(packet, Unsubscribe):
        if not packet.topics:
            raise MalformedPacket("UNSUBSCRIBE: no topic filter")
        body = struct.pack("!H", packet.packet_id) + b"".join(encode_string(t, "topic filter") for t in packet.topics)
        return _frame(0xA2, body)
    if isinstance(packet, Connect):
        return _encode_connect(packet)
    raise MalformedPacket(f"encode: {type(packet).__name__} is not an MQTT packet")


def _encode_connect(c: Connect) -> bytes:
    flags = 0
    if c.clean_session:
        flags |= 2
    payload = [encode_string(c.client_id, "client identifier")]
    if c.will_topic is not None:
        flags |= 4 | (c.will_qos << 3) | (0x20 if c.will_retain else 0)
        payload.append(encode_string(c.will_topic, "will topic"))
        payload.append(_encode_bytes(c.will_payload, "will message"))
    if c.username is not None:
        flags |= 0x80
        payload.append(encode_string(c.username, "user name"))
    if c.password is not None:
        flags |= 0x40
        payload.append(_encode_bytes(c.password, "password"))
    head = encode_string(c.protocol_name, "protocol name") + struct.pack("!BBH", c.protocol_level, flags, c.keep_alive)
    return _frame(0x10, head + b"".join(payload))
