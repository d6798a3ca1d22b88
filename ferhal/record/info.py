"""``ferhal info FILE``: what a session holds (duration, topics, counts, rates, sizes, gaps), as text or JSON."""

from __future__ import annotations

from typing import Any

from .format import SessionError
from .reader import Reader

#: a pause longer than this between two messages of one topic is reported as a gap
GAP_S = 1.0


def summarize(path: str, *, gap_s: float = GAP_S) -> dict[str, Any]:
    """One pass over the file: per-topic counts, bytes, rates and gaps; the file's own facts.

    A damaged file (a crashed recorder's) is summarized up to the damage; ``damage`` then says where.
    Not MCAP at all is a SessionError.
    """
    r = Reader(path, lenient=True)
    topics: dict[str, dict[str, Any]] = {}
    first = last = None
    for e in r.entries():
        first = e.log_time if first is None else min(first, e.log_time)
        last = e.log_time if last is None else max(last, e.log_time)
        t = topics.get(e.topic)
        if t is None:
            t = topics[e.topic] = {"messages": 0, "bytes": 0, "retained": 0, "encoding": e.encoding,
                                   "first": e.log_time, "last": e.log_time, "gaps": 0, "longest_gap_s": 0.0}
        t["messages"] += 1
        t["bytes"] += len(e.data)
        if e.retained:
            t["retained"] += 1
        elif t["messages"] > 1:
            gap = (e.log_time - t["last"]) / 1e9
            if gap > gap_s:
                t["gaps"] += 1
            t["longest_gap_s"] = round(max(t["longest_gap_s"], gap), 3)
        t["last"] = e.log_time
    s = r.session
    if s.header is None:
        raise SessionError(s.error or f"{path}: no MCAP header")
    duration = (last - first) / 1e9 if first is not None and last is not None else 0.0
    for t in topics.values():
        span = (t.pop("last") - t.pop("first")) / 1e9
        t["rate_hz"] = round((t["messages"] - 1) / span, 2) if span > 0 else 0.0
    recorder = s.metadata.get("ferhal.recorder", {})
    return {
        "file": path,
        "file_bytes": s.size,
        "complete": s.complete,
        "damage": s.error,
        "library": s.header.library if s.header else "",
        "profile": s.header.profile if s.header else "",
        "start_ns": first,
        "duration_s": round(duration, 3),
        "messages": sum(t["messages"] for t in topics.values()),
        "payload_bytes": sum(t["bytes"] for t in topics.values()),
        "chunks": s.chunks,
        "compression": sorted(s.compressions),
        "compressed_bytes": s.chunk_compressed,
        "uncompressed_bytes": s.chunk_uncompressed,
        "dropped": int(recorder.get("dropped", "0")),
        "session": s.metadata.get("ferhal.session", {}),
        "topics": dict(sorted(topics.items())),
    }


def format_info(info: dict[str, Any]) -> str:
    """The summary as an aligned text table."""
    ratio = info["uncompressed_bytes"] / info["compressed_bytes"] if info["compressed_bytes"] else 1.0
    lines = [
        f"file:        {info['file']} ({info['file_bytes']} bytes{', complete' if info['complete'] else ''})",
        f"duration:    {info['duration_s']:.3f} s",
        f"messages:    {info['messages']} ({info['payload_bytes']} payload bytes), dropped by the recorder: "
        f"{info['dropped']}",
        f"chunks:      {info['chunks']} ({', '.join(info['compression']) or '-'}, {ratio:.2f}x)",
        "topics:",
    ]
    width = max((len(t) for t in info["topics"]), default=5)
    lines.append(f"  {'topic':<{width}}  {'msgs':>7} {'bytes':>11} {'rate/s':>8} {'retained':>8} {'gaps>1s':>7} "
                 f"{'longest gap':>11}  encoding")
    for name, t in info["topics"].items():
        lines.append(f"  {name:<{width}}  {t['messages']:>7} {t['bytes']:>11} {t['rate_hz']:>8.2f} "
                     f"{t['retained']:>8} {t['gaps']:>7} {t['longest_gap_s']:>10.3f}s  {t['encoding']}")
    if info["damage"]:
        lines.append(f"DAMAGED: {info['damage']}")
    return "\n".join(lines)
