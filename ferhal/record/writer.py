"""Write sessions: the mcap package's chunked Writer, one channel per (topic, retained, encoding), split by size."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from ferhal.protocol import decode

from .format import (
    CHANNEL_RETAINED,
    MESSAGE_ENCODING,
    PROFILE,
    RAW_ENCODING,
    SCHEMA_ENCODING,
    SCHEMA_NAME,
    SESSION_METADATA,
    schema_bytes,
)

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_U64 = (1 << 64) - 1


def split_name(base: Path, index: int) -> Path:
    """``session.mcap``, then ``session-001.mcap``, ``session-002.mcap``, ... for each split."""
    return base if index == 0 else base.with_name(f"{base.stem}-{index:03d}{base.suffix}")


class SessionWriter:
    """One recording, possibly split over several files; every method is called from one thread."""

    def __init__(self, path: str | os.PathLike[str], *, compression: str = "zstd", chunk_size: int = 1 << 20,
                 split_size: int | None = None, metadata: dict[str, str] | None = None) -> None:
        from ferhal import __version__

        self.base = Path(path)
        self.compression = compression
        self.chunk_size = chunk_size
        self.split_size = split_size
        self.metadata = dict(metadata or {})
        self.library = f"ferhal {__version__}"
        self.paths: list[Path] = []
        self.messages = 0
        self.payload_bytes = 0
        self.raw_messages = 0
        self._w: Writer | None = None
        self._f: Any = None
        self._open(split_name(self.base, 0))

    def _open(self, path: Path) -> None:
        self._f = open(path, "wb")
        self.paths.append(path)
        self._w = Writer(self._f, chunk_size=self.chunk_size, compression=COMPRESSIONS[self.compression],
                         enable_data_crcs=True)
        self._w.start(profile=PROFILE, library=self.library)
        self._schema = self._w.register_schema(SCHEMA_NAME, SCHEMA_ENCODING, schema_bytes())
        self._channels: dict[tuple[str, bool, str], int] = {}
        self._w.add_metadata(SESSION_METADATA, {**self.metadata, "part": str(len(self.paths) - 1)})
        self._f.flush()

    @property
    def path(self) -> Path:
        return self.paths[-1]

    @property
    def file_bytes(self) -> int:
        """Bytes of the current file handed to the OS so far."""
        return int(self._f.tell())

    def channel(self, topic: str, retained: bool, encoding: str = MESSAGE_ENCODING) -> int:
        """The id of the channel for this topic, retained flag and message encoding (registered on first use)."""
        key = (topic, retained, encoding)
        cid = self._channels.get(key)
        if cid is None:
            assert self._w is not None
            meta = {CHANNEL_RETAINED: "true"} if retained else {}
            cid = self._w.register_channel(topic, encoding, self._schema if encoding == MESSAGE_ENCODING else 0,
                                           meta)
            self._channels[key] = cid
        return cid

    def write(self, cid: int, log_time: int, publish_time: int, data: bytes, sequence: int = 0) -> None:
        """Add one message to the current chunk; split to the next file past ``split_size``."""
        assert self._w is not None
        self._w.add_message(cid, log_time, data, publish_time, sequence)
        self.messages += 1
        self.payload_bytes += len(data)
        if self.split_size is not None and self.file_bytes >= self.split_size:
            self._w.finish()
            self._f.close()
            self._open(split_name(self.base, len(self.paths)))

    def add_received(self, topic: str, payload: bytes, retained: bool, log_time: int) -> None:
        """A message as it came from the broker: its ``stamp`` becomes publish_time; non-protocol bytes go raw."""
        try:
            msg = decode(payload)
        except Exception:  # not protocol v1 (or a decoder bug): kept as raw bytes, never lost
            self.raw_messages += 1
            self.write(self.channel(topic, retained, RAW_ENCODING), log_time, log_time, payload)
            return
        stamp_ns = msg.stamp * 1000
        self.write(self.channel(topic, retained), log_time, stamp_ns if stamp_ns <= _U64 else log_time, payload,
                   msg.seq)

    def flush(self) -> None:
        """Close the chunk in progress and hand it to the OS (what a SIGKILL then cannot take away)."""
        assert self._w is not None
        self._w.flush()

    def close(self, final_metadata: dict[str, str] | None = None) -> None:
        """Write ``final_metadata`` (record ``ferhal.recorder``), the summary (indexes, statistics, CRCs); close."""
        if self._w is not None:
            if final_metadata:
                self._w.add_metadata("ferhal.recorder", final_metadata)
            self._w.finish()
            self._w = None
            self._f.close()

    def abandon(self) -> None:
        """Close the file without a summary after a write error (the chunks already written stay readable)."""
        self._w = None
        try:
            self._f.close()
        except OSError:
            pass
