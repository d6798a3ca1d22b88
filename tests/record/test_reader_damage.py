"""The session reader against MCAP files built byte by byte: bad chunks, bad records, files that change or vanish.

Records are laid out by hand from the MCAP specification (opcode, uint64 length, body; strings as
uint32 length + bytes), so the reader is not checked against the writer it ships with.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import lz4.frame
import pytest
import zstandard

from ferhal.record.format import SessionError
from ferhal.record.reader import Reader

MAGIC = b"\x89MCAP0\r\n"
HEADER, FOOTER, CHANNEL, MESSAGE, CHUNK, DATA_END = 0x01, 0x02, 0x04, 0x05, 0x06, 0x0F


def _s(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _rec(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _header() -> bytes:
    return _rec(HEADER, _s("ferhal") + _s("hand"))


def _channel(cid: int = 1, topic: str = "ferhal/expressions/esr9") -> bytes:
    return _rec(CHANNEL, struct.pack("<HH", cid, 0) + _s(topic) + _s("cbor") + struct.pack("<I", 0))


def _message(cid: int = 1, seq: int = 1, data: bytes = b"\xa0") -> bytes:
    return _rec(MESSAGE, struct.pack("<HIQQ", cid, seq, 1_000 * seq, 900 * seq) + data)


def _chunk(records: bytes, compression: str = "", data: bytes | None = None, size: int | None = None,
           crc: int | None = None) -> bytes:
    payload = records if data is None else data
    body = (struct.pack("<QQQI", 0, 0, len(records) if size is None else size,
                        zlib.crc32(records) if crc is None else crc)
            + _s(compression) + struct.pack("<Q", len(payload)) + payload)
    return _rec(CHUNK, body)


def _end() -> bytes:
    return _rec(DATA_END, struct.pack("<I", 0)) + _rec(FOOTER, struct.pack("<QQI", 0, 0, 0)) + MAGIC


def _file(tmp_path: Path, *records: bytes, end: bool = True) -> Path:
    path = tmp_path / "s.mcap"
    path.write_bytes(MAGIC + b"".join(records) + (_end() if end else b""))
    return path


def _error(path: Path) -> str:
    with pytest.raises(SessionError) as info:
        list(Reader(path).entries())
    return str(info.value)


#: where the first record after the header starts: magic 8 + header record (9 + 4 + 6 + 4 + 4)
AFTER_HEADER = 8 + 9 + 18


def test_a_hand_built_file_reads_back_including_a_skipped_record_inside_a_chunk(tmp_path: Path) -> None:
    unknown = _rec(0x07, b"\x01\x00" + bytes(6))  # a message index inside a chunk: skipped, its bytes bounded
    path = _file(tmp_path, _header(), _chunk(_channel() + unknown + _message(seq=7, data=b"\xa1\x01\x02")))
    reader = Reader(path)
    got = list(reader.entries())
    assert [(e.topic, e.sequence, e.log_time, e.publish_time, e.data, e.encoding) for e in got] == [
        ("ferhal/expressions/esr9", 7, 7000, 6300, b"\xa1\x01\x02", "cbor")]
    assert reader.session.complete and reader.session.chunks == 1 and reader.session.compressions == {"none"}


def test_an_unknown_compression_is_named(tmp_path: Path) -> None:
    path = _file(tmp_path, _header(), _chunk(_channel(), compression="brotli"))
    assert _error(path) == (f"chunk at byte {AFTER_HEADER} uses compression 'brotli': "
                            "ferhal reads zstd, lz4 or none")


@pytest.mark.parametrize("method", ["zstd", "lz4"])
def test_corrupt_compressed_data_is_named(tmp_path: Path, method: str) -> None:
    path = _file(tmp_path, _header(), _chunk(_channel(), compression=method, data=b"not compressed at all"))
    assert _error(path).startswith(f"chunk at byte {AFTER_HEADER}: {method} data is corrupt (")


@pytest.mark.parametrize("method", ["zstd", "lz4"])
def test_a_chunk_larger_than_one_step_is_inflated_whole(tmp_path: Path, method: str) -> None:
    big = bytes(range(256)) * (6 * 1024)  # 1.5 MiB: more than the 1 MiB the reader inflates per step
    records = _channel() + _message(data=big)
    packed = zstandard.ZstdCompressor().compress(records) if method == "zstd" else lz4.frame.compress(records)
    path = _file(tmp_path, _header(), _chunk(records, compression=method, data=packed))
    reader = Reader(path)
    got = list(reader.entries())
    assert len(got) == 1 and got[0].data == big
    assert reader.session.chunk_uncompressed == len(records) and reader.session.compressions == {method}


def test_a_record_that_does_not_parse_is_named_with_its_offset(tmp_path: Path) -> None:
    path = _file(tmp_path, _rec(HEADER, struct.pack("<I", 50) + b"short"))  # a profile of 50 bytes in 5
    message = _error(path)
    assert message.startswith(f"{path}: malformed Header record at byte 8 (")


def test_a_chunk_that_ends_inside_a_record(tmp_path: Path) -> None:
    path = _file(tmp_path, _header(), _chunk(_channel() + b"\x05\x00\x00"))
    assert _error(path) == f"{path}: chunk at byte {AFTER_HEADER} ends inside a record"


def test_a_record_in_a_chunk_longer_than_the_chunk(tmp_path: Path) -> None:
    path = _file(tmp_path, _header(), _chunk(struct.pack("<BQ", MESSAGE, 100) + b"abc"))
    assert _error(path) == (f"{path}: a record in the chunk at byte {AFTER_HEADER} declares 100 bytes, "
                            "the chunk has 3 left")


def test_a_message_on_a_channel_never_defined(tmp_path: Path) -> None:
    path = _file(tmp_path, _header(), _channel(cid=1), _message(cid=9))
    where = AFTER_HEADER + len(_channel(cid=1))
    assert _error(path) == (f"{path}: a message at byte {where} names channel 9, "
                            "which no earlier channel record defines")


def test_lenient_reading_keeps_what_came_before_the_damage(tmp_path: Path) -> None:
    path = _file(tmp_path, _header(), _channel(), _message(seq=1), _message(cid=9, seq=2))
    reader = Reader(path, lenient=True)
    got = list(reader.entries())
    assert [e.sequence for e in got] == [1]
    assert reader.session.error is not None and "names channel 9" in reader.session.error
    assert not reader.session.complete


def test_a_file_that_shrinks_while_being_read(tmp_path: Path) -> None:
    path = _file(tmp_path, _header(), _channel(), _message(data=bytes(1000)))
    reader = Reader(path)  # its size is taken now
    cut = AFTER_HEADER + len(_channel()) + 20
    os.truncate(path, cut)
    assert _error_from(reader) == f"{path} changed while being read (at byte {AFTER_HEADER + len(_channel())})"


def _error_from(reader: Reader) -> str:
    with pytest.raises(SessionError) as info:
        list(reader.entries())
    return str(info.value)


def test_a_file_that_vanishes_before_reading(tmp_path: Path) -> None:
    path = _file(tmp_path, _header())
    reader = Reader(path)
    path.unlink()
    assert _error_from(reader) == f"cannot open {path}: No such file or directory"
