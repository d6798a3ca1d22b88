"""The YARP ``tcp`` carrier's framing (docs/YARP.md, "Port connections"): pure byte builders and checks.

A connection starts with an 8-byte header naming the carrier and the sender's port name; each
message is ``YA 0A 00 00 00 RP``, a 10-byte index header, the block lengths, a reply length of 0
and the blocks: an 8-byte port command (``~d`` expects a reply, ``~D`` does not) and the bottle.
"""

from __future__ import annotations

import struct

from ferhal.errors import DriverError

#: carrier header: 'Y' 'A' <7777 + code, int32 LE> 'R' 'P'
TCP_HEADER = b"YA\xe4\x1e\x00\x00RP"
MAX_ACK_BYTES = 64 * 1024
MAX_NAME_BYTES = 1024


class CarrierError(DriverError):
    """The peer broke the tcp carrier's protocol (bad header, bad ack, absurd length)."""


def hello(sender: str) -> bytes:
    """What a tcp-with-acks sender writes first: the carrier header and its own port name."""
    name = sender.encode("utf-8")
    if len(name) > MAX_NAME_BYTES:
        raise CarrierError(f"sender port name of {len(name)} bytes is too long")
    return TCP_HEADER + struct.pack("<i", len(name) + 1) + name + b"\0"


def check_yarp_frame(frame: bytes, what: str) -> int:
    """The int32 inside an 8-byte ``YA <int32> RP`` frame (header reply or ack)."""
    if len(frame) != 8 or frame[:2] != b"YA" or frame[6:] != b"RP":
        raise CarrierError(f"{what}: expected 8 bytes 'YA....RP', got {frame[:8]!r}")
    return int(struct.unpack("<i", frame[2:6])[0])


def command(reply: bool) -> bytes:
    """The 8-byte port command before a bottle: ``~d`` (a reply is expected) or ``~D`` (streaming)."""
    return b"\0\0\0\0~" + (b"d" if reply else b"D") + b"\0\x01"


def message(blocks: list[bytes]) -> bytes:
    """One message: the index (block count, block lengths, reply length 0) then the blocks."""
    if not 0 < len(blocks) < 256:
        raise CarrierError(f"a message has 1 to 255 blocks, not {len(blocks)}")
    index = bytes([len(blocks), 1]) + b"\xff" * 8
    lengths = b"".join(struct.pack("<i", len(b)) for b in blocks)
    return b"YA\x0a\x00\x00\x00RP" + index + lengths + struct.pack("<i", 0) + b"".join(blocks)


def bottle_message(bottle: bytes, reply: bool) -> bytes:
    """A message carrying one bottle as a ``~d`` or ``~D`` command."""
    return message([command(reply), bottle])


#: the port command that ends a connection politely (a text command ``q``)
GOODBYE = message([b"\x02\0\0\0~\0\0\x01q\0"])

__all__ = ["GOODBYE", "TCP_HEADER", "CarrierError", "bottle_message", "check_yarp_frame", "command", "hello",
           "message"]
