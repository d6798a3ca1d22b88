"""Byte-stream framing (docs/PROTOCOL.md §2): COBS(message + CRC-16/CCITT-FALSE) + 0x00, and a Deframer."""

from __future__ import annotations

import binascii
import logging
from collections import Counter
from typing import Any

from .codec import decode, encode
from .errors import FramingError, ProtocolError

log = logging.getLogger(__name__)

DEFAULT_MAX_MESSAGE = 4096


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor.

    That is exactly what the standard library's ``binascii.crc_hqx`` computes with init 0xFFFF
    (the C implementation, some 25x faster than a table in Python).
    """
    return binascii.crc_hqx(data, crc)


def cobs_encode(data: bytes | bytearray | memoryview) -> bytes:
    """Consistent Overhead Byte Stuffing (Cheshire & Baker): the result contains no 0x00."""
    data = bytes(data)
    out = bytearray()
    i = 0
    while True:
        z = data.find(0, i, i + 254)
        if z == -1:
            block = data[i : i + 254]
            if len(block) == 254:
                out.append(0xFF)
                out += block
                i += 254
                continue
            out.append(len(block) + 1)
            out += block
            return bytes(out)
        out.append(z - i + 1)
        out += data[i:z]
        i = z + 1


def cobs_decode(data: bytes | bytearray | memoryview) -> bytes:
    """Undo COBS; raises FramingError on a zero byte or a group running past the end."""
    data = bytes(data)
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise FramingError(f"COBS error: zero byte at offset {i} inside a frame", reason="cobs")
        end = i + code
        if end > n:
            raise FramingError(
                f"COBS error: group at offset {i} runs {end - n} byte(s) past the frame end", reason="cobs"
            )
        block = data[i + 1 : end]
        if 0 in block:
            raise FramingError(f"COBS error: zero byte inside the group at offset {i}", reason="cobs")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def frame_bytes(message: bytes) -> bytes:
    """Frame already-encoded message bytes for a byte stream."""
    c = crc16(message)
    return cobs_encode(message + bytes((c >> 8, c & 0xFF))) + b"\x00"


def frame(msg: Any) -> bytes:
    """Encode ``msg`` and frame it: COBS(message + CRC16 big-endian) + 0x00."""
    return frame_bytes(encode(msg))


def unframe(payload: bytes) -> bytes:
    """The message bytes of one frame's content (without its 0x00), after COBS and CRC checks."""
    raw = cobs_decode(payload)
    if len(raw) < 3:
        raise FramingError(
            f"frame too short: {len(raw)} byte(s) after COBS, need a message and a CRC", reason="short"
        )
    body, got = raw[:-2], (raw[-2] << 8) | raw[-1]
    want = crc16(body)
    if got != want:
        raise FramingError(f"CRC mismatch: frame says 0x{got:04x}, message gives 0x{want:04x}", reason="crc")
    return body


class Deframer:
    """Incremental receiver: feed bytes in pieces of any size, get complete messages back.

    Bad frames (COBS, CRC, oversize, undecodable) are dropped and counted by reason in
    ``errors``; the receiver resynchronises at the next 0x00 and never loses the frame after.
    """

    def __init__(self, max_message_size: int = DEFAULT_MAX_MESSAGE, *, decode_messages: bool = True) -> None:
        if max_message_size < 1:
            raise ValueError(f"max_message_size = {max_message_size}: must be at least 1")
        self.max_message_size = max_message_size
        self.decode_messages = decode_messages
        # COBS adds one byte per 254 plus one; the CRC adds two.
        self._max_frame = max_message_size + 2 + (max_message_size + 2) // 254 + 1
        self._buf = bytearray()
        self._overflow = False
        self.frames = 0
        self.errors: Counter[str] = Counter()
        self.last_error: str | None = None

    @property
    def dropped(self) -> int:
        """How many frames were dropped, for any reason."""
        return sum(self.errors.values())

    def _drop(self, reason: str, detail: str) -> None:
        self.errors[reason] += 1
        self.last_error = detail
        log.debug("dropped frame (%s): %s", reason, detail)

    def feed(self, chunk: bytes | bytearray | memoryview) -> list[Any]:
        """Take the next bytes of the stream; return the messages completed by them, in order."""
        out: list[Any] = []
        chunk = bytes(chunk)
        start = 0
        while True:
            z = chunk.find(0, start)
            if z == -1:
                self._append(chunk[start:])
                return out
            self._append(chunk[start:z])
            self._finish(out)
            start = z + 1

    def _append(self, piece: bytes) -> None:
        if self._overflow or not piece:
            return
        if len(self._buf) + len(piece) > self._max_frame:
            self._overflow = True
            self._buf.clear()
            return
        self._buf += piece

    def _finish(self, out: list[Any]) -> None:
        if self._overflow:
            self._overflow = False
            self._drop("size", f"frame longer than {self._max_frame} bytes (max message {self.max_message_size})")
            return
        if not self._buf:
            return  # back-to-back delimiters are idle fill, not frames
        content = bytes(self._buf)
        self._buf.clear()
        try:
            body = unframe(content)
        except FramingError as exc:
            self._drop(exc.reason, str(exc))
            return
        if len(body) > self.max_message_size:
            self._drop("size", f"message of {len(body)} bytes over the limit {self.max_message_size}")
            return
        if self.decode_messages:
            try:
                msg: Any = decode(body)
            except ProtocolError as exc:
                self._drop("decode", str(exc))
                return
        else:
            msg = body
        self.frames += 1
        out.append(msg)
