"""Turn what the recogniser is given (a BGR array or a FrameMessage in any encoding) into pixels, cheaply."""

from __future__ import annotations

import os
import re
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from ferhal.protocol.errors import ProtocolError
from ferhal.protocol.limits import DEFAULT_MAX_PIXELS

# protocol v1 frame encodings (docs/PROTOCOL.md §1, key 22)
JPEG, PNG, BGR8, RGB8, MONO8 = 0, 1, 2, 3, 4
_CHANNELS = {BGR8: 3, RGB8: 3, MONO8: 1}
_ORDER = {BGR8: "bgr", RGB8: "rgb", MONO8: "grey"}
_LABEL = {JPEG: "jpeg", PNG: "png"}

# DEFAULT_MAX_PIXELS (ferhal.protocol.limits): the pixel budget (width × height) a frame may claim
# before anything is decoded: 8 MP, sized for cameras (4K UHD is 8.3 MP: send it resized);
# ``--max-pixels`` / topology ``max_pixels`` change it
#: JPEG segments read while looking for the frame header: real files have a few dozen
_MAX_JPEG_SEGMENTS = 1024
_FILL = re.compile(rb"\xff+")


class ImageError(ProtocolError):
    """An image or frame cannot be read as pixels; the text names the field, the value and the rule."""


@dataclass(frozen=True)
class Image:
    """Pixels (H, W, 3) or (H, W) uint8 and their channel order: ``bgr``, ``rgb`` or ``grey``."""

    pixels: np.ndarray
    order: str

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])

    def grey(self) -> np.ndarray:
        """The single-channel version (a view when already grey)."""
        import cv2

        if self.order == "grey":
            return self.pixels
        return cv2.cvtColor(self.pixels, cv2.COLOR_BGR2GRAY if self.order == "bgr" else cv2.COLOR_RGB2GRAY)


def from_array(array: Any) -> Image:
    """A numpy image: (H, W, 3) BGR as OpenCV gives it, or (H, W) / (H, W, 1) grey."""
    if not isinstance(array, np.ndarray):
        raise ImageError(f"image: got {type(array).__name__}, expected a numpy array or a FrameMessage")
    if array.size == 0:
        raise ImageError(f"image: shape {array.shape} is empty")
    if array.dtype != np.uint8:
        raise ImageError(f"image: dtype {array.dtype}, expected uint8")
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[:, :, 0]
    if array.ndim == 2:
        return Image(array, "grey")
    if array.ndim == 3 and array.shape[2] == 3:
        return Image(array, "bgr")
    raise ImageError(f"image: shape {array.shape}, expected (H, W, 3) BGR or (H, W) grey")


def set_opencv_budget(max_pixels: int = DEFAULT_MAX_PIXELS) -> bool:
    """Set OpenCV's own decoder limit (``OPENCV_IO_MAX_IMAGE_PIXELS``) to the pixel budget.

    OpenCV reads the variable once, when cv2 is imported, so this works only before that: it
    returns False (and changes nothing) when cv2 is already loaded; ferhal's own check still holds.
    """
    if "cv2" in sys.modules:
        return False
    os.environ["OPENCV_IO_MAX_IMAGE_PIXELS"] = str(int(max_pixels))
    return True


def max_pixels_arg(text: str) -> int:
    """argparse type of ``--max-pixels``: a whole number of pixels >= 1."""
    import argparse

    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a whole number of pixels >= 1 (width x height)")
    return n


def check_budget(w: int, h: int, max_pixels: int, what: str = "frame") -> None:
    """ImageError when a w×h image is over the pixel budget (checked before any decoding)."""
    if w * h > max_pixels:
        raise ImageError(
            f"{what}: {w}x{h} = {w * h} pixels is over the pixel budget of {max_pixels} "
            "(raise --max-pixels / max_pixels, or send smaller frames)"
        )


def from_frame(msg: Any, max_pixels: int = DEFAULT_MAX_PIXELS) -> Image:
    """A FrameMessage: jpeg/png decoded with cv2.imdecode, raw encodings viewed in place (no copy).

    Compressed bytes are checked before OpenCV sees them: the container (magic bytes) must be the
    labelled one, its header must state the labelled size, and that size must be within the
    pixel budget ``max_pixels``. Anything else is an ImageError, never a decode.
    """
    enc, w, h, data = int(msg.encoding), int(msg.width), int(msg.height), msg.data
    if not data:
        raise ImageError(f"frame data: empty ({w}x{h}, encoding {enc}); a frame must carry an image")
    check_budget(w, h, max_pixels)
    buf = np.frombuffer(data, dtype=np.uint8)
    if enc in (JPEG, PNG):
        import cv2

        kind = _LABEL[enc]
        found = sniff(data)
        if found != kind:
            what = f"a {found} image" if found else "no image format ferhal knows"
            raise ImageError(
                f"frame data: {len(data)} bytes do not decode as {kind}: they are {what} "
                f"(labelled {kind}); refused, not decoded"
            )
        # The header's size is checked before decoding: a few bytes can claim a huge image, and
        # OpenCV would allocate it (or raise cv2.error past its pixel limit).
        claimed = header_size(data, enc)
        if claimed is None:
            raise ImageError(f"frame data: no {kind} frame header with the image size found; refused, not decoded")
        if claimed != (w, h):
            raise ImageError(
                f"frame data: decodes to {claimed[0]}x{claimed[1]} but width x height say {w}x{h} "
                f"(from the {kind} header, not decoded)"
            )
        try:
            img = cv2.imdecode(buf, cv2.IMREAD_ANYCOLOR)  # 8-bit grey or BGR, alpha dropped
        except cv2.error as exc:
            first = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
            raise ImageError(f"frame data: {len(data)} bytes of {kind} refused by OpenCV: {first}") from None
        if img is None:
            raise ImageError(f"frame data: {len(data)} bytes do not decode as {kind} (corrupt or truncated)")
        if img.shape[1] != w or img.shape[0] != h:
            raise ImageError(
                f"frame data: decodes to {img.shape[1]}x{img.shape[0]} but width x height say {w}x{h}"
            )
        return from_array(img)
    if enc not in _CHANNELS:
        raise ImageError(f"frame encoding: {enc} is not one of 0 jpeg, 1 png, 2 bgr8, 3 rgb8, 4 mono8")
    c = _CHANNELS[enc]
    if buf.size != w * h * c:
        raise ImageError(
            f"frame data: {buf.size} bytes, but {w}x{h}x{c} = {w * h * c} are required for "
            f"encoding {_ORDER[enc]}8"
        )
    pixels = buf.reshape(h, w) if c == 1 else buf.reshape(h, w, c)
    return Image(pixels, _ORDER[enc])


def to_image(obj: Any, max_pixels: int = DEFAULT_MAX_PIXELS) -> Image:
    """Accept an Image, a numpy array or anything frame-shaped (width, height, encoding, data)."""
    if isinstance(obj, Image):
        return obj
    if isinstance(obj, np.ndarray):
        return from_array(obj)
    if all(hasattr(obj, a) for a in ("width", "height", "encoding", "data")):
        return from_frame(obj, max_pixels)
    raise ImageError(f"image: got {type(obj).__name__}, expected a numpy array or a FrameMessage")


#: JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic): they carry the size
_SOF = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF))


def sniff(data: bytes | memoryview) -> str | None:
    """The image container named by the first bytes (jpeg, png, tiff, webp, bmp, gif, ...), or None."""
    head = bytes(data[:16])
    for magic, name in _MAGIC:
        if head.startswith(magic):
            return name
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "webp"
    if len(head) >= 2 and head[0] == 0x50 and 0x31 <= head[1] <= 0x37:  # P1..P7
        return "pnm"
    return None


#: magic bytes of the formats OpenCV can decode (and so would, whatever the frame's label)
_MAGIC = (
    (b"\xff\xd8\xff", "jpeg"),
    (b"\x89PNG\r\n\x1a\n", "png"),
    (b"II*\x00", "tiff"),
    (b"MM\x00*", "tiff"),
    (b"II+\x00", "tiff"),
    (b"MM\x00+", "tiff"),
    (b"BM", "bmp"),
    (b"GIF8", "gif"),
    (b"\x00\x00\x00\x0cjP  ", "jpeg2000"),
    (b"\xff\x4f\xff\x51", "jpeg2000"),
    (b"v/1\x01", "openexr"),
    (b"#?RADIANCE", "hdr"),
    (b"#?RGBE", "hdr"),
    (b"\x59\xa6\x6a\x95", "sunraster"),
    (b"\xff\x0a", "jpegxl"),
    (b"\x00\x00\x00\x0cJXL ", "jpegxl"),
)


def header_size(data: bytes | memoryview, enc: int) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR or a JPEG's start-of-frame, or None if not found.

    The JPEG scan walks segment by segment over the whole buffer (a frame header after 128 KB
    of APP segments is found), reading at most a thousand segments; it never copies the data.
    """
    if enc == PNG:
        if len(data) >= 24 and bytes(data[:8]) == b"\x89PNG\r\n\x1a\n" and bytes(data[12:16]) == b"IHDR":
            return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        return None
    if bytes(data[:2]) != b"\xff\xd8":
        return None
    pos, end = 2, len(data)
    for _ in range(_MAX_JPEG_SEGMENTS):
        if pos + 4 > end or data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill bytes: skip the whole run at once
            run = _FILL.match(data, pos + 1)
            pos = run.end() - 1 if run else pos + 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # stand-alone markers have no length
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2 : pos + 4], "big")
        if marker in _SOF:
            if pos + 9 > end:
                return None
            return int.from_bytes(data[pos + 7 : pos + 9], "big"), int.from_bytes(data[pos + 5 : pos + 7], "big")
        if marker == 0xDA or length < 2:  # start of scan before any frame header, or a broken length
            return None
        pos += 2 + length
    return None
