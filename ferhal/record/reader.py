"""Read a ferhal MCAP file record by record, never trusting a length the file declares.

The ``mcap`` package parses each record's fields; the framing around it is ours: every declared
record length is checked against the bytes left in the file before anything is read, every chunk's
declared uncompressed size against a fixed bound and its CRC, so a truncated or hostile file is a
:class:`SessionError` naming the offset, never an allocation of what the file claims.
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
    Statistics,
)

from .format import CHANNEL_RETAINED, MAX_CHUNK_UNCOMPRESSED, SessionError

MAGIC = b"\x89MCAP0\r\n"
_PREFIX = struct.Struct("<BQ")


@dataclass(frozen=True, slots=True)
class Entry:
    """One recorded message: its topic, receive and publish times (ns since the epoch) and payload bytes."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes
    retained: bool
    encoding: str
    sequence: int


@dataclass
class Session:
    """What reading a file found besides its messages (filled in while :meth:`Reader.entries` runs)."""

    path: str
    size: int
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    chunks: int = 0
    chunk_compressed: int = 0
    chunk_uncompressed: int = 0
    compressions: set[str] = field(default_factory=set)
    complete: bool = False  # the footer and closing magic were read
    error: str | None = None  # lenient reading: why reading stopped early
    good_end: int = 0  # offset just past the last record that was read whole


def _decompress(chunk: Chunk, offset: int) -> bytes:
    size = chunk.uncompressed_size
    if size > MAX_CHUNK_UNCOMPRESSED:
        raise SessionError(f"chunk at byte {offset} declares {size} uncompressed bytes (limit "
                           f"{MAX_CHUNK_UNCOMPRESSED}): corrupt or not written by a sane recorder")
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression in ("zstd", "lz4"):
        try:
            data = _inflate(chunk.compression, chunk.data, size + 1)
        except Exception as exc:  # zstandard.ZstdError, lz4's RuntimeError: both mean corrupt data
            raise SessionError(f"chunk at byte {offset}: {chunk.compression} data is corrupt ({exc})") from None
    else:
        raise SessionError(f"chunk at byte {offset} uses compression {chunk.compression!r}: ferhal reads "
                           f"zstd, lz4 or none")
    if len(data) != size:
        raise SessionError(f"chunk at byte {offset} holds {len(data)} bytes uncompressed, its header says {size}")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise SessionError(f"chunk at byte {offset}: CRC mismatch (the data is corrupt)")
    return data


def _inflate(method: str, data: bytes, limit: int, step: int = 1 << 20) -> bytes:
    """Decompress in steps of ``step`` bytes, stopping at ``limit``: memory follows the real output, not a header."""
    out = bytearray()
    if method == "zstd":
        import zstandard

        with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)) as r:
            while len(out) < limit:
                piece = r.read(min(step, limit - len(out)))
                if not piece:
                    break
                out += piece
        return bytes(out)
    import lz4.frame

    d = lz4.frame.LZ4FrameDecompressor()
    piece = d.decompress(data, max_length=min(step, limit))
    out += piece
    while not d.eof and len(out) < limit:
        piece = d.decompress(b"", max_length=min(step, limit - len(out)))
        if not piece:
            break
        out += piece
    return bytes(out)


class Reader:
    """Iterate the messages of one MCAP file; ``lenient`` stops quietly at damage (for --recover)."""

    def __init__(self, path: str | os.PathLike[str], *, lenient: bool = False) -> None:
        self.path = os.fspath(path)
        self.lenient = lenient
        try:
            size = os.stat(self.path).st_size
        except OSError as exc:
            raise SessionError(f"cannot open {self.path}: {exc.strerror}") from None
        self.session = Session(path=self.path, size=size)

    def entries(self, *, with_data: bool = True) -> Iterator[Entry]:
        """The messages in file order; Session fields are complete once the iterator is exhausted."""
        try:
            f = open(self.path, "rb")
        except OSError as exc:
            raise SessionError(f"cannot open {self.path}: {exc.strerror}") from None
        with f:
            try:
                yield from self._records(f, with_data)
            except SessionError as exc:
                if not self.lenient:
                    raise
                self.session.error = str(exc)

    # -- framing ---------------------------------------------------------------------------

    def _records(self, f: BinaryIO, with_data: bool) -> Iterator[Entry]:
        s = self.session
        where = f"{self.path}"
        if s.size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
            raise SessionError(f"{where} is not an MCAP file (wrong magic at byte 0)")
        s.good_end = pos = len(MAGIC)
        crc = zlib.crc32(MAGIC)
        while True:
            head = f.read(_PREFIX.size)
            if len(head) < _PREFIX.size:
                raise SessionError(f"{where} is truncated at byte {pos} (no footer: the recorder was stopped "
                                   f"hard; `ferhal record --recover {self.path}` rewrites it whole)")
            opcode, length = _PREFIX.unpack(head)
            left = s.size - pos - _PREFIX.size
            if length > left:
                raise SessionError(f"{where}: the record at byte {pos} declares {length} bytes but only {left} "
                                   f"are left (truncated or corrupt; try `ferhal record --recover`)")
            body = f.read(length)
            if len(body) != length:
                raise SessionError(f"{where} changed while being read (at byte {pos})")
            if opcode == Opcode.DATA_END:
                end = self._parse(DataEnd, body, pos)
                if end.data_section_crc not in (0, crc):
                    raise SessionError(f"{where}: data section CRC mismatch (the file is corrupt)")
            else:
                crc = zlib.crc32(body, zlib.crc32(head, crc))
            yield from self._record(opcode, body, pos, with_data)
            pos += _PREFIX.size + length
            s.good_end = pos
            if opcode == Opcode.FOOTER:
                if f.read(len(MAGIC)) != MAGIC:
                    raise SessionError(f"{where}: no closing magic after the footer (truncated)")
                s.complete = True
                return

    def _parse(self, cls: Any, body: bytes, pos: int, *extra: Any) -> Any:
        try:
            return cls.read(ReadDataStream(io.BytesIO(body)), *extra)
        except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
            raise SessionError(f"{self.path}: malformed {cls.__name__} record at byte {pos} "
                               f"({type(exc).__name__})") from None

    def _record(self, opcode: int, body: bytes, pos: int, with_data: bool) -> Iterator[Entry]:
        s = self.session
        if opcode == Opcode.HEADER:
            s.header = self._parse(Header, body, pos)
        elif opcode == Opcode.CHUNK:
            chunk = self._parse(Chunk, body, pos)
            data = _decompress(chunk, pos)
            s.chunks += 1
            s.chunk_compressed += len(chunk.data)
            s.chunk_uncompressed += len(data)
            s.compressions.add(chunk.compression or "none")
            yield from self._chunk_records(data, pos, with_data)
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            yield from self._inner(opcode, body, pos, with_data)
        elif opcode == Opcode.METADATA:
            m = self._parse(Metadata, body, pos)
            s.metadata[m.name] = dict(m.metadata)
        elif opcode == Opcode.STATISTICS:
            s.statistics = self._parse(Statistics, body, pos)
        elif opcode == Opcode.FOOTER:
            self._parse(Footer, body, pos)
        # indexes, attachments, summary offsets and unknown opcodes are skipped (their bytes were bounded)

    def _chunk_records(self, data: bytes, pos: int, with_data: bool) -> Iterator[Entry]:
        i, n = 0, len(data)
        while i < n:
            if n - i < _PREFIX.size:
                raise SessionError(f"{self.path}: chunk at byte {pos} ends inside a record")
            opcode, length = _PREFIX.unpack_from(data, i)
            i += _PREFIX.size
            if length > n - i:
                raise SessionError(f"{self.path}: a record in the chunk at byte {pos} declares {length} bytes, "
                                   f"the chunk has {n - i} left")
            yield from self._inner(opcode, data[i:i + length], pos, with_data)
            i += length

    def _inner(self, opcode: int, body: bytes, pos: int, with_data: bool) -> Iterator[Entry]:
        s = self.session
        if opcode == Opcode.SCHEMA:
            sc = self._parse(Schema, body, pos)
            s.schemas[sc.id] = sc
        elif opcode == Opcode.CHANNEL:
            ch = self._parse(Channel, body, pos)
            s.channels[ch.id] = ch
        elif opcode == Opcode.MESSAGE:
            m = self._parse(Message, body, pos, len(body))
            ch = s.channels.get(m.channel_id)
            if ch is None:
                raise SessionError(f"{self.path}: a message at byte {pos} names channel {m.channel_id}, "
                                   f"which no earlier channel record defines")
            yield Entry(
                topic=ch.topic, log_time=m.log_time, publish_time=m.publish_time,
                data=m.data if with_data else b"", retained=ch.metadata.get(CHANNEL_RETAINED) == "true",
                encoding=ch.message_encoding, sequence=m.sequence,
            )


def read_session(path: str | os.PathLike[str], *, lenient: bool = False) -> tuple[Session, list[Entry]]:
    """All entries of a (small) file at once, with what was found around them."""
    r = Reader(path, lenient=lenient)
    entries = list(r.entries())
    return r.session, entries
