"""Turn what the recogniser is given (a BGR array or a FrameMessage in any encoding) into pixels, cheaply."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ferhal.protocol.errors import ProtocolError

# protocol v1 frame encodings (PROTOCOL.md §1, key 22)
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
        img = cv2.imdecode(buf, cv2.IMREAD_ANYCOLOR)  # 8-bit grey or BGR, alpha dropped
        if img is None:
            kind = "jpeg" if enc == JPEG else "png"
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
