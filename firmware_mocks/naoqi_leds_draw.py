"""Draw Pepper's LEDs (two eye rings of 8, the shoulders, the ears) as a picture, from a LedModel."""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from .files import replace_file
from .naoqi_leds_model import LedModel

WIDTH, HEIGHT = 480, 320
_BACKGROUND = (40, 40, 40)  # BGR
_HEAD = (200, 200, 200)


def _bgr(rgb: int) -> tuple[int, int, int]:
    return (rgb & 0xFF, (rgb >> 8) & 0xFF, (rgb >> 16) & 0xFF)


def _ring(img: np.ndarray, model: LedModel, ring: str, centre: tuple[int, int], radius: int, dot: int,
          t: float) -> None:
    """One ring of LEDs, angle 0 at the top, clockwise as seen from the front (orientation unconfirmed)."""
    for angle, led in model.layout.rings.get(ring, []):
        a = math.radians(angle)
        x = int(round(centre[0] + radius * math.sin(a)))
        y = int(round(centre[1] - radius * math.cos(a)))
        colour = model.led_colour(led, t)
        cv2.circle(img, (x, y), dot, _bgr(colour), -1, cv2.LINE_AA)
        cv2.circle(img, (x, y), dot, (90, 90, 90), 1, cv2.LINE_AA)


def render(model: LedModel, t: float) -> np.ndarray:
    """A BGR image of the LEDs at time ``t``: the face with both eyes and ears, shoulders below."""
    img = np.full((HEIGHT, WIDTH, 3), _BACKGROUND, np.uint8)
    cx = WIDTH // 2
    cv2.ellipse(img, (cx, 120), (150, 105), 0, 0, 360, _HEAD, 2, cv2.LINE_AA)
    # the robot's left eye is on the viewer's right
    _ring(img, model, "RightEye", (cx - 65, 110), 32, 9, t)
    _ring(img, model, "LeftEye", (cx + 65, 110), 32, 9, t)
    _ring(img, model, "RightEar", (cx - 200, 120), 22, 5, t)
    _ring(img, model, "LeftEar", (cx + 200, 120), 22, 5, t)
    chest = _bgr(model.led_colour("ChestLeds", t)) if "ChestLeds" in model.layout.leds else (0, 0, 0)
    for sign in (-1, 1):  # the shoulders, lit by the chest board's LED
        cv2.ellipse(img, (cx + sign * 110, 285), (70, 22), 0, 0, 360, chest, -1, cv2.LINE_AA)
        cv2.ellipse(img, (cx + sign * 110, 285), (70, 22), 0, 0, 360, (90, 90, 90), 1, cv2.LINE_AA)
    cv2.putText(img, "Pepper ALLeds (mock)", (10, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _HEAD, 1, cv2.LINE_AA)
    return img


def save_png(model: LedModel, t: float, path: str | os.PathLike[str]) -> Path:
    """Write the picture at ``t`` to ``path`` atomically (a reader never sees half a file)."""
    target = Path(path)
    ok, data = cv2.imencode(".png", render(model, t))
    if not ok:
        raise OSError(f"cannot encode PNG for {target}")
    return replace_file(target, data.tobytes())  # a private temporary name, then os.replace: links never followed


__all__ = ["HEIGHT", "WIDTH", "render", "save_png"]
