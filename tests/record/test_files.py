"""MCAP files as ferhal writes and reads them, in-process: the mcap library's own reader validates them;
damaged and hostile files are one-line errors that never allocate what the file claims."""

from __future__ import annotations

import io
import random
import struct
import subprocess
import sys
import tracemalloc
import zlib
from importlib import resources
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, State, StatusMessage, encode
from ferhal.record.format import SessionError
from ferhal.record.reader import Reader, read_session
from ferhal.record.recover import recover
from ferhal.record.writer import SessionWriter, split_name

FERHAL = str(Path(sys.executable).with_name("ferhal"))
T0 = 1_700_000_000_000_000_000  # ns


def _payloads() -> list[tuple[str, bytes, bool]]:
    out: list[tuple[str, bytes, bool]] = [
        ("ferhal/status/cam", encode(StatusMessage(source="cam", state=State.ONLINE, stamp=T0 // 1000 - 5)), True)]
    for i in range(40):
        out.append(("ferhal/frames/cam", encode(FrameMessage(source="cam", seq=i, stamp=T0 // 1000 + i * 1000,
                                                             width=8, height=8, encoding=Encoding.JPEG,
                                                             data=random.Random(i).randbytes(3000))), False))
        out.append(("ferhal/expressions/esr9", encode(ExpressionMessage(source="esr9", seq=i, category=i % 8,
                                                                        stamp=T0 // 1000 + i * 1000)), False))
    out.append(("$SYS/broker/uptime", b"42 seconds", False))
    return out


def make_file(path: Path, compression: str = "zstd", **kw) -> list[tuple[str, bytes, bool]]:
    """A session with a retained status, 40 frames and expressions 10 ms apart, one raw $SYS message."""
    items = _payloads()
    w = SessionWriter(path, compression=compression, chunk_size=20_000, metadata={"broker": "test"}, **kw)
    for i, (topic, data, retained) in enumerate(items):
        w.add_received(topic, data, retained, T0 + i * 10_000_000)
    w.close({"dropped": "0"})
    return items


def test_the_mcap_library_validates_every_record_summary_and_crc(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    items = make_file(f)
    with open(f, "rb") as fh:
        records = list(StreamReader(fh, validate_crcs=True, emit_chunks=True).records)
    kinds = {type(r) for r in records}
    for cls in (Header, Schema, Chunk, MessageIndex, Metadata, DataEnd, ChunkIndex, Statistics, SummaryOffset,
                MetadataIndex, Footer, Channel):
        assert cls in kinds, cls.__name__
    data_end = next(r for r in records if isinstance(r, DataEnd))
    assert data_end.data_section_crc != 0  # so validate_crcs really checked it
    chunks = [r for r in records if isinstance(r, Chunk)]
    assert len(chunks) > 3 and all(c.compression == "zstd" and c.uncompressed_crc != 0 for c in chunks)
    header = records[0]
    assert isinstance(header, Header) and header.profile == "ferhal" and header.library.startswith("ferhal ")

    with open(f, "rb") as fh:  # the chunks broken up, CRCs checked again
        inner = list(StreamReader(fh, validate_crcs=True).records)
    messages = [r for r in inner if isinstance(r, Message)]
    channels = {r.id: r for r in inner if isinstance(r, Channel)}
    assert [m.data for m in messages] == [d for _, d, _ in items]
    assert [channels[m.channel_id].topic for m in messages] == [t for t, _, _ in items]
    assert [m.log_time for m in messages] == [T0 + i * 10_000_000 for i in range(len(items))]
    # publish_time is the message's own stamp (µs -> ns); the raw $SYS message keeps its receive time
    assert messages[1].publish_time == T0 and messages[3].publish_time == T0 + 1_000_000
    assert messages[-1].publish_time == messages[-1].log_time
    schema = next(r for r in inner if isinstance(r, Schema))
    assert schema.encoding == "cddl" and schema.name == "ferhal.v1"
    assert schema.data == resources.files("ferhal.protocol").joinpath("ferhal.cddl").read_bytes()
    by_topic = {c.topic: c for c in channels.values()}
    assert by_topic["ferhal/frames/cam"].message_encoding == "cbor"
    assert by_topic["ferhal/frames/cam"].schema_id == schema.id
    assert by_topic["ferhal/status/cam"].metadata == {"ferhal.retained": "true"}
    assert by_topic["ferhal/frames/cam"].metadata == {}
    assert by_topic["$SYS/broker/uptime"].message_encoding == "application/octet-stream"
    assert by_topic["$SYS/broker/uptime"].schema_id == 0

    with open(f, "rb") as fh:  # the summary, through the seeking reader
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == len(items) == 82
        assert summary.statistics.channel_count == 4 and summary.statistics.schema_count == 1
        assert summary.statistics.message_start_time == T0
        assert len(summary.chunk_indexes) == summary.statistics.chunk_count == len(chunks)
        seek = [(ch.topic, m.data) for _, ch, m in reader.iter_messages(log_time_order=False)]
    assert seek == [(t, d) for t, d, _ in items]


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_ferhal_reads_back_what_it_wrote(tmp_path: Path, compression: str) -> None:
    f = tmp_path / "s.mcap"
    items = make_file(f, compression)
    session, entries = read_session(f)
    assert session.complete and session.error is None
    assert [(e.topic, e.data, e.retained) for e in entries] == items
    assert session.compressions == {compression}
    assert session.metadata["ferhal.session"]["broker"] == "test"
    assert session.metadata["ferhal.recorder"] == {"dropped": "0"}


def test_split_size_makes_several_complete_files(tmp_path: Path) -> None:
    base = tmp_path / "s.mcap"
    items = make_file(base, split_size=60_000)
    parts = [split_name(base, i) for i in range(10) if split_name(base, i).exists()]
    assert len(parts) >= 2 and parts[1].name == "s-001.mcap"
    got = []
    for p in parts:
        session, entries = read_session(p)
        assert session.complete and session.statistics is not None
        got += [(e.topic, e.data, e.retained) for e in entries]
    assert got == items


# --------------------------------------------------------------------------- damage


def _records_at(path: Path) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of every top-level record."""
    data = path.read_bytes()
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((pos, op, length))
        pos += 9 + length
        if op == 0x02:  # footer
            break
    return out


def _strict(path: Path) -> str:
    with pytest.raises(SessionError) as info:
        list(Reader(path).entries())
    return str(info.value)


def test_truncated_files_are_clear_errors_and_recover(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    items = make_file(f)
    data = f.read_bytes()
    chunk_ends = [off + 9 + n for off, op, n in _records_at(f) if op == 0x06]
    for cut in (9, 30, chunk_ends[1] + 5, chunk_ends[2], len(data) - 3):
        cut_file = tmp_path / f"cut{cut}.mcap"
        cut_file.write_bytes(data[:cut])
        msg = _strict(cut_file)
        assert "truncated" in msg or "declares" in msg or "no closing magic" in msg, msg
    cut_file = tmp_path / "cut.mcap"
    cut_file.write_bytes(data[: chunk_ends[2] + 100])  # inside the fourth chunk
    r = recover(str(cut_file))
    assert r.stopped and r.out.name == "cut.recovered.mcap"
    session, entries = read_session(r.out)
    assert session.complete
    n = len(entries)
    assert n == r.messages and n >= 3
    assert [(e.topic, e.data) for e in entries] == [(t, d) for t, d, _ in items[:n]]
    assert entries[0].retained


def test_wrong_magic(tmp_path: Path) -> None:
    f = tmp_path / "x.mcap"
    f.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 100)
    assert "not an MCAP file (wrong magic" in _strict(f)
    with pytest.raises(SessionError, match="wrong magic"):
        recover(str(f))


def test_corrupt_chunk_crc(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    make_file(f, "none")
    data = bytearray(f.read_bytes())
    off = next(off for off, op, n in _records_at(f) if op == 0x06)
    data[off + 9 + 200] ^= 0xFF  # a byte of the first chunk's (uncompressed) records
    f.write_bytes(bytes(data))
    assert "CRC mismatch" in _strict(f)


def _measure(fn) -> tuple[str, int]:
    tracemalloc.start()
    try:
        msg = _strict_call(fn)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return msg, peak


def _strict_call(fn) -> str:
    with pytest.raises(SessionError) as info:
        fn()
    return str(info.value)


def test_huge_declared_lengths_allocate_nothing_like_them(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    make_file(f)
    data = bytearray(f.read_bytes())
    recs = _records_at(f)
    chunk_off = next(off for off, op, n in recs if op == 0x06)

    huge_record = bytearray(data)
    struct.pack_into("<Q", huge_record, chunk_off + 1, 3 << 30)  # the chunk record "is" 3 GiB long
    g = tmp_path / "huge-record.mcap"
    g.write_bytes(bytes(huge_record))
    msg, peak = _measure(lambda: list(Reader(g).entries()))
    assert "declares 3221225472 bytes" in msg and peak < 16 << 20, (msg, peak)

    huge_chunk = bytearray(data)  # the chunk "decompresses" to 2^40 bytes
    struct.pack_into("<Q", huge_chunk, chunk_off + 9 + 16, 1 << 40)
    g = tmp_path / "huge-chunk.mcap"
    g.write_bytes(bytes(huge_chunk))
    msg, peak = _measure(lambda: list(Reader(g).entries()))
    assert "declares 1099511627776 uncompressed bytes" in msg and peak < 16 << 20, (msg, peak)

    # a zstd bomb: 20 kB declared, 512 MiB of zeros in fact
    import zstandard

    bomb = zstandard.ZstdCompressor(level=19).compress(b"\0" * (512 << 20))
    body = io.BytesIO()
    body.write(struct.pack("<QQQI", 0, 0, 20_000, 0) + struct.pack("<I", 4) + b"zstd")
    body.write(struct.pack("<Q", len(bomb)) + bomb)
    chunk = body.getvalue()
    g = tmp_path / "bomb.mcap"
    g.write_bytes(bytes(data[:chunk_off]) + struct.pack("<BQ", 0x06, len(chunk)) + chunk)
    msg, peak = _measure(lambda: list(Reader(g).entries()))
    assert "holds 20001 bytes uncompressed, its header says 20000" in msg and peak < 32 << 20, (msg, peak)


def test_info_on_a_bad_file_is_one_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.mcap"
    f.write_bytes(b"hello, not mcap")
    r = subprocess.run([FERHAL, "info", str(f)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "not an MCAP file" in r.stderr
    r = subprocess.run([FERHAL, "info", str(tmp_path / "missing.mcap")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "cannot open" in r.stderr and "Traceback" not in r.stderr


def test_info_on_a_crashed_recording_says_what_it_holds(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    make_file(f)
    data = f.read_bytes()
    chunk_ends = [off + 9 + n for off, op, n in _records_at(f) if op == 0x06]
    f.write_bytes(data[: chunk_ends[1] + 40])  # two whole chunks, then a cut
    whole = sum(1 for _ in Reader(tmp_path / "s.mcap", lenient=True).entries())
    r = subprocess.run([FERHAL, "info", str(f), "--json"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "is damaged or incomplete" in r.stderr and "Traceback" not in r.stderr
    import json

    info = json.loads(r.stdout)
    assert not info["complete"] and info["messages"] == whole > 0 and "truncated" in info["damage"]


def test_data_section_crc_is_checked(tmp_path: Path) -> None:
    f = tmp_path / "s.mcap"
    make_file(f, "none")
    data = bytearray(f.read_bytes())
    off, _op, _n = next(r for r in _records_at(f) if r[1] == 0x0F)  # DataEnd
    struct.pack_into("<I", data, off + 9, zlib.crc32(b"something else"))
    f.write_bytes(bytes(data))
    assert "data section CRC mismatch" in _strict(f)
