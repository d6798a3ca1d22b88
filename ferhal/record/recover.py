"""``ferhal record --recover FILE``: rewrite what a damaged recording still holds as a complete MCAP file."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

from .format import SessionError
from .reader import Reader
from .writer import SessionWriter


@dataclass
class Recovered:
    """What recovery kept and where it stopped."""

    out: Path
    messages: int
    kept_bytes: int  # the input's bytes up to the end of its last whole record
    input_bytes: int
    stopped: str | None  # why reading stopped early (None: the input was complete)


def recover(path: str, out: str | None = None, *, compression: str = "zstd") -> Recovered:
    """Copy every whole chunk's messages of ``path`` (channels, times, bytes as they were) into ``out``."""
    src = Path(path)
    dst = Path(out) if out else src.with_name(f"{src.stem}.recovered{src.suffix or '.mcap'}")
    if dst.resolve() == src.resolve():
        raise SessionError(f"--recover would overwrite {src}: give another -o")
    r = Reader(src, lenient=True)
    entries = r.entries()
    first = next(entries, None)  # reads the header first: a file that is not MCAP at all fails here
    if r.session.header is None:
        raise SessionError(r.session.error or f"{src} holds no MCAP header: nothing to recover")
    meta = dict(r.session.metadata.get("ferhal.session", {}))
    meta["recovered_from"] = str(src)
    w = SessionWriter(dst, compression=compression, metadata=meta)
    n = 0
    try:
        for e in itertools.chain([first] if first is not None else [], entries):
            w.write(w.channel(e.topic, e.retained, e.encoding), e.log_time, e.publish_time, e.data, e.sequence)
            n += 1
    finally:
        w.close()
    s = r.session
    return Recovered(out=dst, messages=n, kept_bytes=s.good_end, input_bytes=s.size, stopped=s.error)

