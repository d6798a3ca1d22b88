"""``ferhal report FILE -o DIR``: a session drawn with OpenCV (timelines, latency, fps) and an index.html.

Pure part: :func:`collect` turns entries into series; the drawing part only paints them.
"""

from __future__ import annotations

import html
import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ferhal.protocol import ExpressionMessage, FrameMessage, decode

from .format import MESSAGE_ENCODING
from .reader import Reader

NAMES = ("neutral", "happy", "sad", "surprise", "fear", "disgust", "anger", "contempt")  # docs/PROTOCOL.md §1
#: BGR colour per category code
COLOURS = ((200, 200, 200), (0, 200, 255), (200, 80, 0), (0, 220, 120), (160, 0, 160), (0, 120, 0), (0, 0, 220),
           (90, 90, 160))
W, LANE, LEFT, TOP = 1000, 34, 230, 40


@dataclass
class Series:
    """What the pictures show, by topic; times are seconds from the session's first message."""

    start_ns: int = 0
    duration: float = 0.0
    #: expression topic -> [(t, category, raw category or None)]
    expressions: dict[str, list[tuple[float, int, int | None]]] = field(default_factory=lambda: defaultdict(list))
    #: topic -> latencies receive - stamp (ms), for frames and expressions
    latency_ms: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    #: topic -> receive times (s), frames and expressions, for the rate plot
    times: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    counts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    #: FER source topic (its messages carry scores or votes) -> {frame seq: category}, for the confusion matrix
    by_frame: dict[str, dict[int, int]] = field(default_factory=lambda: defaultdict(dict))


def collect(path: str) -> Series:
    """One pass over the file: decode protocol messages, keep what the pictures need."""
    s = Series()
    first = None
    for e in Reader(path).entries():
        first = e.log_time if first is None else first
        t = (e.log_time - first) / 1e9
        s.duration = max(s.duration, t)
        s.counts[e.topic] += 1
        if e.encoding != MESSAGE_ENCODING or e.retained:
            continue
        try:
            msg = decode(e.data)
        except Exception:  # noqa: S112 - a message the decoder refuses is not drawn (info counts it)
            continue
        if isinstance(msg, ExpressionMessage):
            s.expressions[e.topic].append((t, int(msg.category), None if msg.raw is None else int(msg.raw)))
            if msg.frame is not None and (msg.scores is not None or msg.votes is not None):
                s.by_frame[e.topic][msg.frame] = int(msg.raw if msg.raw is not None else msg.category)
        elif not isinstance(msg, FrameMessage):
            continue
        s.latency_ms[e.topic].append((e.log_time - msg.stamp * 1000) / 1e6)
        s.times[e.topic].append(t)
    s.start_ns = first or 0
    return s


def _text(img: np.ndarray, text: str, x: int, y: int, scale: float = 0.45, colour=(40, 40, 40)) -> None:
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _x(t: float, duration: float) -> int:
    return LEFT + int((W - LEFT - 20) * (t / duration if duration > 0 else 0))


def _time_axis(img: np.ndarray, y: int, duration: float) -> None:
    cv2.line(img, (LEFT, y), (W - 20, y), (80, 80, 80), 1)
    steps = 10
    for i in range(steps + 1):
        t = duration * i / steps
        x = _x(t, duration)
        cv2.line(img, (x, y), (x, y + 5), (80, 80, 80), 1)
        _text(img, f"{t:.1f}", x - 12, y + 20, 0.4)
    _text(img, "seconds", W - 90, y + 36, 0.4)


def draw_timeline(s: Series) -> np.ndarray:
    """One lane per expression topic (and a thin 'raw' lane under it where raw categories exist)."""
    lanes: list[tuple[str, list[tuple[float, int]]]] = []
    for topic, pts in sorted(s.expressions.items()):
        lanes.append((topic, [(t, c) for t, c, _ in pts]))
        raw = [(t, r) for t, _, r in pts if r is not None]
        if raw:
            lanes.append((topic + " (raw)", raw))
    h = TOP + LANE * max(len(lanes), 1) + 90
    img = np.full((h, W, 3), 255, np.uint8)
    _text(img, "expression timeline (colour = category)", 10, 22, 0.55)
    for i, (name, lane) in enumerate(lanes):
        y = TOP + i * LANE
        _text(img, name[-34:], 8, y + LANE // 2 + 5, 0.4)
        for j, (t, c) in enumerate(lane):
            t_end = lane[j + 1][0] if j + 1 < len(lane) else s.duration
            cv2.rectangle(img, (_x(t, s.duration), y + 4), (max(_x(t_end, s.duration), _x(t, s.duration) + 1),
                          y + LANE - 4), COLOURS[c], -1)
    y = TOP + LANE * max(len(lanes), 1)
    _time_axis(img, y + 4, s.duration)
    for c, name in enumerate(NAMES):  # legend
        x = 10 + c * 120
        cv2.rectangle(img, (x, h - 24), (x + 14, h - 10), COLOURS[c], -1)
        _text(img, name, x + 18, h - 12, 0.4)
    return img


def draw_latency(s: Series, bins: int = 30) -> np.ndarray:
    """A histogram per topic of receive time minus stamp (capture or creation), in milliseconds."""
    topics = sorted(s.latency_ms)
    ph = 150
    img = np.full((40 + ph * max(len(topics), 1), W, 3), 255, np.uint8)
    _text(img, "latency: recorder's receive time - message stamp (ms)", 10, 22, 0.55)
    for i, topic in enumerate(topics):
        vals = np.array(s.latency_ms[topic])
        y0 = 40 + i * ph
        lo, hi = float(vals.min()), float(vals.max())
        hist, edges = np.histogram(vals, bins=bins, range=(lo, hi if hi > lo else lo + 1))
        peak = max(int(hist.max()), 1)
        _text(img, topic[-34:], 8, y0 + 20, 0.4)
        _text(img, f"n={len(vals)} p50={np.percentile(vals, 50):.1f} p99={np.percentile(vals, 99):.1f} ms",
              8, y0 + 40, 0.38)
        bw = (W - LEFT - 20) / bins
        for b, n in enumerate(hist):
            top = y0 + ph - 30 - int((ph - 50) * n / peak)
            cv2.rectangle(img, (LEFT + int(b * bw), top), (LEFT + int((b + 1) * bw) - 1, y0 + ph - 30),
                          (180, 110, 40), -1)
        cv2.line(img, (LEFT, y0 + ph - 30), (W - 20, y0 + ph - 30), (80, 80, 80), 1)
        _text(img, f"{edges[0]:.1f}", LEFT, y0 + ph - 12, 0.38)
        _text(img, f"{edges[-1]:.1f} ms", W - 90, y0 + ph - 12, 0.38)
    return img


def rates(times: list[float], duration: float, width: float = 1.0) -> list[float]:
    """Messages per second in consecutive ``width``-second bins over the session."""
    n = max(int(np.ceil(duration / width)), 1)
    counts = [0] * n
    for t in times:
        counts[min(int(t / width), n - 1)] += 1
    return [c / width for c in counts]


def draw_fps(s: Series) -> np.ndarray:
    """Messages per second over time, one line per frames/expressions topic."""
    h = 320
    img = np.full((h, W, 3), 255, np.uint8)
    _text(img, "messages per second over time", 10, 22, 0.55)
    series = {t: rates(v, s.duration) for t, v in sorted(s.times.items())}
    peak = max((max(r) for r in series.values() if r), default=1.0) or 1.0
    base, top = h - 60, 50
    _time_axis(img, base, s.duration)
    _text(img, f"{peak:.0f}/s", LEFT - 50, top + 5, 0.4)
    for k, (topic, r) in enumerate(series.items()):
        colour = COLOURS[(k + 1) % len(COLOURS)]
        pts = [(_x((i + 0.5) * s.duration / len(r), s.duration), base - int((base - top) * v / peak))
               for i, v in enumerate(r)]
        cv2.polylines(img, [np.array(pts, np.int32)], False, colour, 2, cv2.LINE_AA)
        _text(img, topic[-30:], 8, top + 20 * k + 20, 0.4, colour)
    return img


def confusion(a: dict[int, int], b: dict[int, int]) -> list[list[int]]:
    """8x8 counts: row = source a's category, column = source b's, over the frames both classified."""
    m = [[0] * 8 for _ in range(8)]
    for frame in a.keys() & b.keys():
        m[a[frame]][b[frame]] += 1
    return m


def draw_confusion(m: list[list[int]], name_a: str, name_b: str) -> np.ndarray:
    """The matrix as a grid of cells, darker for more frames, with the counts written in."""
    cell, left, top = 60, 110, 70
    img = np.full((top + 8 * cell + 60, left + 8 * cell + 20, 3), 255, np.uint8)
    total = sum(map(sum, m))
    agree = sum(m[i][i] for i in range(8))
    _text(img, f"rows {name_a[-28:]}, columns {name_b[-28:]}: {agree}/{total} frames agree", 10, 22, 0.45)
    peak = max(max(r) for r in m) or 1
    for i in range(8):
        _text(img, NAMES[i], 8, top + i * cell + cell // 2 + 5, 0.4)
        _text(img, NAMES[i][:7], left + i * cell + 4, top - 8, 0.38)
        for j in range(8):
            shade = 255 - int(200 * m[i][j] / peak)
            x, y = left + j * cell, top + i * cell
            cv2.rectangle(img, (x, y), (x + cell - 2, y + cell - 2), (255, shade, shade), -1)
            if m[i][j]:
                _text(img, str(m[i][j]), x + 8, y + cell // 2 + 5, 0.45, (0, 0, 0) if shade > 120 else (255, 255, 255))
    return img


def write_report(path: str, out: str | os.PathLike[str]) -> Path:
    """Write timeline.png, latency.png, fps.png and index.html into ``out``; returns the index's path."""
    s = collect(path)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    pictures = {"timeline.png": draw_timeline(s), "latency.png": draw_latency(s), "fps.png": draw_fps(s)}
    sources = sorted(t for t, v in s.by_frame.items() if v)[:4]
    pairs = [(a, b) for i, a in enumerate(sources) for b in sources[i + 1:]]
    confusions = ""
    for k, (a, b) in enumerate(pairs, 1):
        m = confusion(s.by_frame[a], s.by_frame[b])
        total = sum(map(sum, m))
        if not total:
            continue
        pictures[f"confusion-{k}.png"] = draw_confusion(m, a, b)
        agree = 100.0 * sum(m[i][i] for i in range(8)) / total
        confusions += (f"<p>{html.escape(a)} vs {html.escape(b)}: {total} frames classified by both, "
                       f"{agree:.1f} % agree (per-frame categories).</p><img src=\"confusion-{k}.png\" "
                       f"alt=\"confusion matrix\">")
    for name, img in pictures.items():
        if not cv2.imwrite(str(folder / name), img):
            raise OSError(0, f"OpenCV could not write {folder / name}")
    rows = "".join(f"<tr><td>{html.escape(t)}</td><td>{n}</td></tr>" for t, n in sorted(s.counts.items()))
    shown = "".join(
        f"<tr><td>{html.escape(t)}</td><td>{html.escape(', '.join(_changes(p)))}</td></tr>"
        for t, p in sorted(s.expressions.items()))
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>ferhal session {html.escape(Path(path).name)}</title>
<style>body{{font-family:sans-serif;max-width:1040px;margin:auto}}td{{padding:2px 10px}}</style></head>
<body><h1>Session {html.escape(Path(path).name)}</h1>
<p>{s.duration:.1f} s, {sum(s.counts.values())} messages.</p>
<h2>Expressions</h2><img src="timeline.png" alt="expression timeline">
<table><tr><th>topic</th><th>expressions in order (changes only)</th></tr>{shown}</table>
{"<h2>Two FER sources</h2>" + confusions if confusions else ""}
<h2>Latency</h2><img src="latency.png" alt="latency histograms">
<h2>Rates</h2><img src="fps.png" alt="messages per second">
<h2>Topics</h2><table><tr><th>topic</th><th>messages</th></tr>{rows}</table>
</body></html>
"""
    index = folder / "index.html"
    index.write_text(page, encoding="utf-8")
    return index


def _changes(points: list[tuple[float, int, int | None]]) -> list[str]:
    out: list[str] = []
    for _, c, _ in points:
        if not out or out[-1] != NAMES[c]:
            out.append(NAMES[c])
    return out
