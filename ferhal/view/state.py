"""The view's pure core: bus messages in, a bounded set of versioned JSON items out (no I/O, no asyncio).

Each thing the page shows is one *item* (``frame:<camera>``, ``model:<name>``, ``robot:<name>``,
``nodes``, ``timeline``, ``stats``, ``drops``) with a version number. A viewer remembers the
version it last sent of each item and sends only the newest one: a slow viewer skips versions
instead of queueing them, so its memory is bounded by the number of items, never by the bus rate.
"""

from __future__ import annotations

import base64
import json
import statistics
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ferhal.protocol import (
    Encoding,
    ExpressionMessage,
    FrameMessage,
    ProtocolError,
    StatusMessage,
    decode,
    now_us,
)

#: how many of each kind of thing the view keeps; more are dropped (and counted) so a topic flood stays bounded
MAX_CAMERAS = 16
MAX_ROBOTS = 16
MAX_MODELS = 16
MAX_NODES = 256
#: payload limits (DECISIONS: expressions and statuses <= 4 KiB; frames by the pixel budget, here bytes)
MAX_SMALL_PAYLOAD = 4096
MAX_FRAME_PAYLOAD = 8 * 1024 * 1024
#: the timeline's length, seconds, and its bound in points
TIMELINE_S = 60.0
TIMELINE_POINTS = 6000
#: a status older than this (seconds) is marked stale: three heartbeats of 5 s
STALE_AFTER_S = 15.0
_LAST_DROPS = 8
#: distinct drop reasons counted by name; later new ones are counted together (reasons carry seqs and names)
MAX_DROP_REASONS = 32
OTHER_DROPS = "other reasons (see the last drops)"

CATEGORY_NAMES = ("neutral", "happy", "sad", "surprise", "fear", "disgust", "anger", "contempt")


def _name(topic: str) -> str:
    return topic.rsplit("/", 1)[-1]


def _p50(values: list[float]) -> float | None:
    return round(statistics.median(values), 1) if values else None


@dataclass
class FrameSlot:
    """The newest frame of one camera, with its image ready for a browser (made once per frame, lazily)."""

    msg: FrameMessage
    received: float
    _data_url: str | None = None

    def data_url(self) -> str | None:
        """The image as a ``data:`` URL (JPEG/PNG as they came; raw pixels compressed to JPEG once)."""
        if self._data_url is None:
            self._data_url = image_data_url(self.msg)
        return self._data_url


def image_data_url(msg: FrameMessage) -> str | None:
    """A data URL a browser shows for ``msg``; None when the bytes are not the image they claim to be."""
    data = msg.data
    if msg.encoding == Encoding.JPEG:
        return "data:image/jpeg;base64," + base64.b64encode(data).decode() if data[:3] == b"\xff\xd8\xff" else None
    if msg.encoding == Encoding.PNG:
        return "data:image/png;base64," + base64.b64encode(data).decode() if data[:8] == b"\x89PNG\r\n\x1a\n" else None
    import cv2
    import numpy as np

    arr = np.frombuffer(data, np.uint8).reshape(msg.height, msg.width, msg.encoding.channels)
    if msg.encoding == Encoding.RGB8:
        arr = arr[:, :, ::-1]
    ok, buf = cv2.imencode(".jpg", arr, [cv2.IMWRITE_JPEG_QUALITY, 80])
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode() if ok else None


@dataclass
class _Rate:
    """Arrival times of the last few seconds, for a frames-per-second figure."""

    times: deque[float] = field(default_factory=lambda: deque(maxlen=256))

    def add(self, t: float) -> None:
        self.times.append(t)

    def fps(self, now: float, window: float = 3.0) -> float:
        recent = [t for t in self.times if now - t <= window]
        if len(recent) < 2:
            return 0.0
        span = recent[-1] - recent[0]
        return round((len(recent) - 1) / span, 1) if span > 0 else 0.0


class ViewState:
    """Everything the page shows, fed from the bus thread, read by the web server; thread-safe."""

    def __init__(self, clock: Callable[[], float] = time.time, allow_commands: bool = False) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self.allow_commands = allow_commands
        self.frames: dict[str, FrameSlot] = {}
        self.models: dict[str, ExpressionMessage] = {}
        self.robots: dict[str, ExpressionMessage] = {}
        self.statuses: dict[str, tuple[StatusMessage, float]] = {}
        self.timeline: deque[tuple[float, str, int, int | None]] = deque(maxlen=TIMELINE_POINTS)
        self.drops: Counter[str] = Counter()
        self.last_drops: deque[str] = deque(maxlen=_LAST_DROPS)
        self.viewers = 0
        self.viewers_gone = 0
        self._rates: dict[str, _Rate] = {}
        self._model_lat: deque[float] = deque(maxlen=200)
        self._robot_lat: dict[str, deque[float]] = {}
        self._versions: dict[str, int] = {}
        self._version = 0
        self.on_change: Callable[[], None] = lambda: None
        self._json_cache: dict[str, tuple[int | None, str]] = {}

    # -- in: bus messages ------------------------------------------------------------------------

    def _bump(self, key: str) -> None:
        self._version += 1
        self._versions[key] = self._version

    def drop(self, reason: str, topic: str = "") -> None:
        """Count a message the view did not take, and remember the last few reasons for the page."""
        with self._lock:
            key = reason if reason in self.drops or len(self.drops) < MAX_DROP_REASONS else OTHER_DROPS
            self.drops[key] += 1
            where = f" on {topic[:80]}" if topic else ""
            self.last_drops.append(f"{reason}{where}")
            self._bump("drops")
        self.on_change()

    def ingest(self, topic: str, payload: bytes) -> None:
        """Take one bus payload (any topic the view subscribes to); bad ones are dropped and counted."""
        limit = MAX_FRAME_PAYLOAD if topic.startswith("ferhal/frames/") else MAX_SMALL_PAYLOAD
        if len(payload) > limit:
            self.drop(f"oversize payload ({len(payload)} bytes > {limit})", topic)
            return
        try:
            msg = decode(payload)
        except ProtocolError as exc:
            self.drop(f"undecodable: {str(exc)[:120]}", topic)
            return
        except Exception as exc:  # a decoder bug must not stop the view
            self.drop(f"decoder failed: {type(exc).__name__}", topic)
            return
        self.take(topic, msg)

    def take(self, topic: str, msg: Any) -> None:
        """Take one decoded message."""
        now = self._clock()
        name = _name(topic)
        kind = topic.split("/")[1] if topic.count("/") >= 2 else ""
        with self._lock:
            if kind == "frames" and isinstance(msg, FrameMessage):
                if name not in self.frames and len(self.frames) >= MAX_CAMERAS:
                    reason = "too many cameras"
                else:
                    if msg.encoding in (Encoding.JPEG, Encoding.PNG) and image_data_url_check(msg) is False:
                        reason = f"frame {msg.seq} of {name}: its {msg.encoding.name.lower()} bytes are not an image"
                    else:
                        self.frames[name] = FrameSlot(msg, now)
                        self._rates.setdefault(name, _Rate()).add(now)
                        self._bump(f"frame:{name}")
                        reason = ""
            elif kind == "shown" and isinstance(msg, ExpressionMessage):
                if name not in self.robots and len(self.robots) >= MAX_ROBOTS:
                    reason = "too many robots"
                else:
                    self.robots[name] = msg
                    self.models.pop(name, None)
                    self._versions.pop(f"model:{name}", None)
                    if msg.shown_at is not None and msg.shown_at >= msg.stamp:
                        self._robot_lat.setdefault(name, deque(maxlen=200)).append((msg.shown_at - msg.stamp) / 1000)
                    self.timeline.append((now, name, int(msg.category), None))
                    self._bump(f"robot:{name}")
                    reason = ""
            elif kind == "expressions" and isinstance(msg, ExpressionMessage):
                if name in self.robots:
                    reason = ""  # a decision for a robot: what it shows comes on ferhal/shown/<robot>
                elif name not in self.models and len(self.models) >= MAX_MODELS:
                    reason = "too many expression sources"
                else:
                    self.models[name] = msg
                    self._model_lat.append(max(0.0, (now_us() - msg.stamp) / 1000))
                    raw = int(msg.raw) if msg.raw is not None else None
                    self.timeline.append((now, name, int(msg.category), raw))
                    self._bump(f"model:{name}")
                    reason = ""
            elif kind == "status" and isinstance(msg, StatusMessage):
                node = topic.split("/", 2)[2]
                if node not in self.statuses and len(self.statuses) >= MAX_NODES:
                    reason = "too many nodes"
                else:
                    self.statuses[node] = (msg, now)
                    self._bump("nodes")
                    reason = ""
            else:
                reason = f"a {type(msg).__name__} where the view expects another kind"
        if reason:
            self.drop(reason, topic)
        else:
            self.on_change()

    def tick(self) -> None:
        """Refresh the items that change with time alone (ages, fps, the timeline window); call ~2 Hz."""
        with self._lock:
            now = self._clock()
            while self.timeline and now - self.timeline[0][0] > TIMELINE_S:
                self.timeline.popleft()
            for key in ("nodes", "timeline", "stats"):
                self._bump(key)
        self.on_change()

    # -- out: JSON items -------------------------------------------------------------------------

    def versions(self) -> dict[str, int]:
        """Item -> its current version."""
        with self._lock:
            return dict(self._versions)

    def item(self, key: str) -> dict[str, Any] | None:
        """The JSON-ready payload of one item now (None when it is gone)."""
        with self._lock:
            now = self._clock()
            kind, _, name = key.partition(":")
            if kind == "frame":
                slot = self.frames.get(name)
                if slot is None:
                    return None
                m = slot.msg
                return {"camera": name, "seq": m.seq, "stamp": m.stamp, "width": m.width, "height": m.height,
                        "image": slot.data_url()}
            if kind == "model":
                e = self.models.get(name)
                if e is None:
                    return None
                cam = self.frames.get(name)
                box = None
                if e.face is not None and cam is not None:  # as fractions of the frame the model saw
                    x, y, w, h = e.face
                    cw, ch = cam.msg.width, cam.msg.height
                    box = [x / cw, y / ch, w / cw, h / ch]
                elif e.face is not None:
                    box = list(e.face)
                return {"name": name, "category": CATEGORY_NAMES[e.category],
                        "raw": CATEGORY_NAMES[e.raw] if e.raw is not None else None,
                        "confidence": e.confidence, "box": box, "box_is_fraction": cam is not None,
                        "frame": e.frame, "stamp": e.stamp}
            if kind == "robot":
                r = self.robots.get(name)
                if r is None:
                    return None
                return {"name": name, "category": CATEGORY_NAMES[r.category], "commands": list(r.commands or ()),
                        "colours": {g: f"#{c:06x}" for g, c in r.colour_map.items()},
                        "stamp": r.stamp, "shown_at": r.shown_at, "seq": r.seq}
            if kind == "nodes":
                rows = []
                for node, (s, _got) in sorted(self.statuses.items()):
                    age = max(0.0, now - s.stamp / 1e6)
                    rows.append({"node": node, "state": s.state.name.lower(), "detail": s.detail or "",
                                 "age": round(age, 1), "stale": age > STALE_AFTER_S})
                return {"nodes": rows, "stale_after": STALE_AFTER_S}
            if kind == "timeline":
                # a robot's decisions seen before its first shown message were taken for a model: left out
                pts = [[round(t - now, 2), n, CATEGORY_NAMES[c], CATEGORY_NAMES[r] if r is not None else None]
                       for t, n, c, r in self.timeline if r is None or n not in self.robots]
                return {"window": TIMELINE_S, "points": pts}
            if kind == "stats":
                robots = {n: _p50(list(v)) for n, v in self._robot_lat.items()}
                return {"fps": {c: r.fps(now) for c, r in self._rates.items()},
                        "decision_ms_p50": _p50(list(self._model_lat)), "robot_ms_p50": robots,
                        "viewers": self.viewers, "viewers_gone": self.viewers_gone,
                        "allow_commands": self.allow_commands}
            if kind == "drops":
                return {"counts": dict(self.drops), "total": sum(self.drops.values()), "last": list(self.last_drops)}
            return None

    def item_json(self, key: str) -> str | None:
        """``item(key)`` as compact JSON; a frame's is made once per version, whatever the number of browsers."""
        version = self._versions.get(key)
        if key.startswith("frame:"):
            cached = self._json_cache.get(key)
            if cached is not None and cached[0] == version:
                return cached[1]
        it = self.item(key)
        text = None if it is None else json.dumps(it, separators=(",", ":"))
        if key.startswith("frame:") and text is not None:
            self._json_cache[key] = (version, text)
        return text


def image_data_url_check(msg: FrameMessage) -> bool:
    """False when a JPEG/PNG frame's bytes do not start as that format says (a cheap check, no decoding)."""
    if msg.encoding == Encoding.JPEG:
        return msg.data[:3] == b"\xff\xd8\xff"
    if msg.encoding == Encoding.PNG:
        return msg.data[:8] == b"\x89PNG\r\n\x1a\n"
    return True
