"""Size limits of messages per kind and topic (docs/PROTOCOL.md §4), checked before a payload is decoded."""

from __future__ import annotations

#: an expression or status message is at most this many bytes (a full expression is about 120)
SMALL_MESSAGE_BYTES = 4096
#: the default pixel budget of a frame (width × height): 8 MP, sized for cameras
DEFAULT_MAX_PIXELS = 8_000_000
#: a frame's map around its image bytes (keys, source, sizes) stays under this
FRAME_OVERHEAD = 4096
#: the default topics that carry expressions and statuses (and shown expressions)
SMALL_TOPICS = ("ferhal/expressions/", "ferhal/status/", "ferhal/shown/")


def max_frame_bytes(max_pixels: int = DEFAULT_MAX_PIXELS) -> int:
    """The largest frame message within a pixel budget: a raw bgr8 image (3 bytes a pixel) plus its map."""
    return 3 * int(max_pixels) + FRAME_OVERHEAD


def topic_limit(topic: str, max_pixels: int = DEFAULT_MAX_PIXELS) -> int:
    """The most bytes a payload on ``topic`` may have: 4 KiB on the expression and status topics, else a frame's."""
    if topic.startswith(SMALL_TOPICS):
        return SMALL_MESSAGE_BYTES
    return max_frame_bytes(max_pixels)
