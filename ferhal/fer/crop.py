"""Face crops prepared as a model's metadata says: colour, square, margin (or the old pad/grow), resize,
scaling, layout."""

from __future__ import annotations

import math

import numpy as np

from .detect import Box
from .images import Image
from .metadata import ModelInfo

_CONVERT = {
    ("bgr", "grey"): "COLOR_BGR2GRAY",
    ("rgb", "grey"): "COLOR_RGB2GRAY",
    ("bgr", "rgb"): "COLOR_BGR2RGB",
    ("rgb", "bgr"): "COLOR_RGB2BGR",
    ("grey", "bgr"): "COLOR_GRAY2BGR",
    ("grey", "rgb"): "COLOR_GRAY2RGB",
}


def margin_region(box: Box, info: ModelInfo, width: int, height: int) -> tuple[int, int, int, int]:
    """(x1, y1, x2, y2) of a proportional crop: the box (squared if the model says so) grown by
    ``crop_margin`` times its side on each side, then clamped to the image, so a whole-image box is
    the whole image at every size."""
    x, y, w, h = (float(v) for v in box)
    if info.crop_square:  # elongate the shorter side, centred
        side = max(w, h)
        x, y, w, h = x - (side - w) / 2, y - (side - h) / 2, side, side
    m = info.crop_margin or 0.0
    x1, y1, x2, y2 = x - m * w, y - m * h, x + w + m * w, y + h + m * h
    return (
        max(0, round(x1)),
        max(0, round(y1)),
        min(width, round(x2)),
        min(height, round(y2)),
    )


def crop_region(box: Box, info: ModelInfo) -> tuple[int, int, int, int]:
    """(x1, y1, x2, y2) of the old pixel crop (``crop_pad``/``crop_grow`` metadata, as the fer package
    crops); may reach ``crop_pad`` pixels outside the image."""
    x, y, w, h = box
    if info.crop_square:  # elongate the shorter side, centred
        if h > w:
            x -= (h - w) // 2
            w = h
        elif w > h:
            y -= (w - h) // 2
            h = w
    g = info.crop_grow
    return x - g, y - g, x + w + g, y + h + g


def _cut(pixels: np.ndarray, region: tuple[int, int, int, int], pad: int, fill: float) -> np.ndarray | None:
    """The region, clipped to the image padded by ``pad`` and filled with ``fill`` outside the image."""
    import cv2

    H, W = pixels.shape[:2]
    x1, y1, x2, y2 = region
    x1, y1 = max(x1, -pad), max(y1, -pad)
    x2, y2 = min(x2, W + pad), min(y2, H + pad)
    if x2 <= x1 or y2 <= y1:
        return None
    ix1, iy1, ix2, iy2 = max(x1, 0), max(y1, 0), min(x2, W), min(y2, H)
    if ix2 <= ix1 or iy2 <= iy1:
        return None
    sub = pixels[iy1:iy2, ix1:ix2]
    border = (iy1 - y1, y2 - iy2, ix1 - x1, x2 - ix2)
    if any(border):
        value = fill if pixels.ndim == 2 else (fill,) * pixels.shape[2]
        sub = cv2.copyMakeBorder(sub, *border, borderType=cv2.BORDER_CONSTANT, value=value)
    return sub


def eye_angle(landmarks: tuple[tuple[float, float], ...]) -> float:
    """Degrees the eye line (YuNet's first two landmarks) is turned from level; positive = clockwise on screen."""
    (rx, ry), (lx, ly) = landmarks[0], landmarks[1]
    return math.degrees(math.atan2(ly - ry, lx - rx))


def aligned(src: np.ndarray, box: Box, info: ModelInfo, angle: float) -> np.ndarray:
    """The proportional crop of ``box`` turned by ``angle`` degrees about the box centre (eyes level),
    straight at the model's input size; pixels from outside the image repeat its border."""
    import cv2

    x, y, bw, bh = box
    if info.crop_square:
        bw = bh = max(bw, bh)
    m = info.crop_margin or 0.0
    sw, sh = bw * (1 + 2 * m), bh * (1 + 2 * m)
    w, h = info.input_size
    cx, cy = box[0] + box[2] / 2, box[1] + box[3] / 2
    rot = cv2.getRotationMatrix2D((cx, cy), angle, 1.0)
    scale = np.array([[w / sw, 0], [0, h / sh]])
    mat = scale @ rot
    mat[:, 2] += np.array([w / 2, h / 2]) - scale @ np.array([cx, cy])
    return cv2.warpAffine(src, mat, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def prepare(
    image: Image,
    boxes: list[Box],
    info: ModelInfo,
    grey: np.ndarray | None = None,
    angles: list[float] | None = None,
) -> tuple[np.ndarray, list[int]]:
    """A float32 batch for the model, and the indexes of the boxes that gave a crop; ``angles`` (degrees per
    box, from landmarks) turn proportional crops upright."""
    import cv2

    src, order = (grey, "grey") if info.color == "grey" and grey is not None else (image.pixels, image.order)
    fill = 0.0
    proportional = info.crop_margin is not None
    if info.crop_pad and not proportional:  # the fer package pads with the mean of the image's bottom two rows
        fill = float(src[-2:].mean())
    H, W = src.shape[:2]
    w, h = info.input_size
    c = info.channels
    batch = np.empty((len(boxes), h, w, c), dtype=np.float32)
    kept: list[int] = []
    for i, box in enumerate(boxes):
        if proportional and angles is not None and angles[i]:
            face = aligned(src, box, info, angles[i])
        else:
            if proportional:
                sub = _cut(src, margin_region(box, info, W, H), 0, fill)
            else:
                sub = _cut(src, crop_region(box, info), info.crop_pad, fill)
            if sub is None:
                continue
            face = cv2.resize(sub, (w, h))
        if order != info.color:
            face = cv2.cvtColor(face, getattr(cv2, _CONVERT[(order, info.color)]))
        batch[len(kept)] = face.reshape(h, w, c)
        kept.append(i)
    batch = batch[: len(kept)]
    a = info.scaling()
    batch *= a.a
    if a.b:
        batch += a.b
    if info.layout == "nchw":
        batch = np.ascontiguousarray(batch.transpose(0, 3, 1, 2))
    return batch, kept
