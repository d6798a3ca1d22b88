"""Turn what the recogniser is given (a BGR array or a FrameMessage in any encoding) into pixels, cheaply."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ferhal.protocol.errors import ProtocolError

# protocol v1 frame encodings (docs/PROTOCOL.md §1, key 22)
JPEG, PNG, BGR8, RGB8, MONO8 = 0, 1, 2, 3, 4
_CHANNELS = {BGR8: 3, RGB8: 3, MONO8: 1}
_ORDER = {BGR8: "bgr", RGB8: "rgb", MONO8: "grey"}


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


def from_frame(msg: Any) -> Image:
    """A FrameMessage: jpeg/png decoded with cv2.imdecode, raw encodings viewed in place (no copy)."""
    import cv2

    enc, w, h, data = int(msg.encoding), int(msg.width), int(msg.height), msg.data
    if not data:
        raise ImageError(f"frame data: empty ({w}x{h}, encoding {enc}); a frame must carry an image")
    buf = np.frombuffer(data, dtype=np.uint8)
    if enc in (JPEG, PNG):
        kind = "jpeg" if enc == JPEG else "png"
        # The header's size is checked before decoding: a few bytes can claim a huge image, and
        # OpenCV would allocate it (or raise cv2.error past its pixel limit).
        claimed = header_size(bytes(data[:65536]), enc)
        if claimed is not None and claimed != (w, h):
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


def to_image(obj: Any) -> Image:
    """Accept an Image, a numpy array or anything frame-shaped (width, height, encoding, data)."""
    if isinstance(obj, Image):
        return obj
    if isinstance(obj, np.ndarray):
        return from_array(obj)
    if all(hasattr(obj, a) for a in ("width", "height", "encoding", "data")):
        return from_frame(obj)
    raise ImageError(f"image: got {type(obj).__name__}, expected a numpy array or a FrameMessage")


#: JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic): they carry the size
_SOF = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF))


def header_size(data: bytes, enc: int) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR or a JPEG's start-of-frame, or None if not found (OpenCV decides)."""
    if enc == PNG:
        if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR" and len(data) >= 24:
            return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        return None
    if data[:2] != b"\xff\xd8":
        return None
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # stand-alone markers have no length
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2 : pos + 4], "big")
        if marker in _SOF:
            if pos + 9 > len(data):
                return None
            return int.from_bytes(data[pos + 7 : pos + 9], "big"), int.from_bytes(data[pos + 5 : pos + 7], "big")
        if marker == 0xDA or length < 2:  # start of scan before any frame header, or a broken length
            return None
        pos += 2 + length
    return None
