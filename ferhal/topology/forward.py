"""Forwards: republish messages from one topic (pattern) to others, on this or another broker.

A forward of frames may resize and re-encode them on the way (the reference system sends the
model 320×240 JPEG whatever the camera gives) and may be rate-limited. A forward that changes
nothing passes the payload bytes through untouched; one that transforms frames works on the
newest frame only (a worker thread on a keep-latest subscription), so a slow re-encode never
builds a backlog.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Any

import numpy as np

from ferhal.errors import FerhalError
from ferhal.fer.images import DEFAULT_MAX_PIXELS
from ferhal.protocol import Encoding, FrameMessage, ProtocolError

log = logging.getLogger(__name__)

#: what a forward can re-encode frames as (the camera's encoders)
REENCODINGS = (Encoding.JPEG, Encoding.PNG, Encoding.BGR8)


def transform_frame(
    msg: FrameMessage,
    size: tuple[int, int] | None,
    encoding: Encoding | None,
    quality: int = 85,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> FrameMessage:
    """Resize and/or re-encode a frame, keeping its source, seq and capture stamp.

    Decoding is the FER runner's (``ferhal.fer.images``), encoding the camera's
    (``ferhal.fer.cam.make_frame``); rgb8 and mono8 frames that must change come out as bgr8
    unless another encoding is asked for. Frames over the pixel budget ``max_pixels`` are refused
    (ImageError) before decoding.
    """
    target = encoding if encoding is not None else msg.encoding
    if (size is None or size == (msg.width, msg.height)) and target is msg.encoding:
        return msg
    from ferhal.fer.cam import make_frame
    from ferhal.fer.images import from_frame

    if target not in REENCODINGS:
        if encoding is not None:
            names = ", ".join(e.name.lower() for e in REENCODINGS)
            raise ProtocolError(f"a forward re-encodes frames as {names}, not {target.name.lower()}")
        target = Encoding.BGR8
    import cv2

    image = from_frame(msg, max_pixels)
    px = image.pixels
    if image.order == "rgb":
        px = np.ascontiguousarray(px[:, :, ::-1])
    elif image.order == "grey":
        px = cv2.cvtColor(px, cv2.COLOR_GRAY2BGR)
    return make_frame(px, encoding=target, source=msg.source, seq=msg.seq, stamp=msg.stamp, size=size,
                      quality=quality)


class RateLimit:
    """Let at most ``rate`` events per second through (0 = unlimited); the rest are refused."""

    def __init__(self, rate: float) -> None:
        self.interval = 1.0 / rate if rate > 0 else 0.0
        self._next = 0.0

    def allow(self, now: float | None = None) -> bool:
        """True if an event may pass now (a tenth of an interval of jitter is tolerated)."""
        if not self.interval:
            return True
        t = time.monotonic() if now is None else now
        if t + 0.1 * self.interval < self._next:
            return False
        self._next = max(self._next, t) + self.interval
        return True


class Forward:
    """One running forward: ``start()`` subscribes, ``stop()`` ends it; counters in ``stats``."""

    def __init__(
        self,
        bus: Any,
        source: str,
        to: list[str],
        *,
        out_bus: Any | None = None,
        resize: tuple[int, int] | None = None,
        encoding: str = "",
        quality: int = 85,
        max_rate: float = 0.0,
        label: str = "forward",
        max_pixels: int = DEFAULT_MAX_PIXELS,
    ) -> None:
        self.bus = bus
        self.out_bus = out_bus or bus
        self.source = source
        self.to = list(to)
        self.resize = tuple(resize) if resize else None
        self.encoding = Encoding[encoding.upper()] if encoding else None
        self.quality = quality
        self.limit = RateLimit(max_rate)
        self.label = label
        self.max_pixels = max_pixels
        self.stats: Counter[str] = Counter()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sub: Any = None
        self._latest: Any = None

    @property
    def transforms(self) -> bool:
        """True when frames are resized or re-encoded on the way."""
        return self.resize is not None or self.encoding is not None

    def start(self) -> Forward:
        """Subscribe and begin forwarding."""
        if self.transforms:
            self._latest = self.bus.latest(self.source)
            self._thread = threading.Thread(target=self._work, name=self.label, daemon=True)
            self._thread.start()
        else:
            self._sub = self.bus.subscribe(self.source, self._pass_through, raw=True)
        log.info("%s: %s -> %s%s", self.label, self.source, ", ".join(self.to),
                 f" (resize {self.resize}, {self.encoding.name.lower() if self.encoding else 'same'})"
                 if self.transforms else "")
        return self

    def _send(self, payload: Any) -> None:
        for t in self.to:
            self.out_bus.publish(t, payload)
        self.stats["forwarded"] += 1

    def _pass_through(self, topic: str, payload: bytes) -> None:
        if not self.limit.allow():
            self.stats["rate_dropped"] += 1
            return
        self._send(payload)

    def _work(self) -> None:
        while not self._stop.is_set():
            item = self._latest.get(timeout=0.2)
            if item is None:
                continue
            topic, msg = item
            if not isinstance(msg, FrameMessage):
                self._send(msg)  # only frames are transformed; others pass
                continue
            if not self.limit.allow():
                self.stats["rate_dropped"] += 1
                continue
            try:
                out = transform_frame(msg, self.resize, self.encoding, self.quality,  # type: ignore[arg-type]
                                      self.max_pixels)
            except FerhalError as exc:  # undecodable, or not re-encodable: drop it, keep forwarding
                self.stats["bad_frames"] += 1
                log.warning("%s: dropped a frame from %s: %s", self.label, topic, exc)
                continue
            self._send(out)

    def stop(self) -> None:
        """Unsubscribe and stop the worker."""
        self._stop.set()
        if self._sub is not None:
            self._sub.cancel()
        if self._latest is not None:
            self._latest.close()
        if self._thread is not None:
            self._thread.join(timeout=2)
