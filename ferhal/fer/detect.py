"""Face detection with OpenCV's Haar cascade, on a downscaled copy for speed, boxes back in image pixels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ferhal.errors import ConfigError, ModelError

Box = tuple[int, int, int, int]  # x, y, w, h


@dataclass(frozen=True)
class DetectorConfig:
    """The reference run's settings (docs/HARDWARE.md §4) plus the width detection runs at."""

    cascade: str = "haarcascade_frontalface_default.xml"
    scale_factor: float = 1.2
    min_neighbors: int = 9
    min_size: int = 60  # pixels of the original image
    # detect on a copy shrunk by the largest whole factor that keeps it at least this wide; 0 = full size
    detect_width: int = 320

    def __post_init__(self) -> None:
        if self.scale_factor <= 1.0:
            raise ConfigError(f"scale_factor={self.scale_factor}: must be > 1")
        if self.min_neighbors < 0 or self.min_size < 1 or self.detect_width < 0:
            raise ConfigError(
                f"min_neighbors={self.min_neighbors}, min_size={self.min_size}, "
                f"detect_width={self.detect_width}: must be >= 0, >= 1, >= 0"
            )


class FaceDetector:
    """Finds frontal faces in a grey image."""

    def __init__(self, config: DetectorConfig | None = None) -> None:
        import os

        import cv2

        self.config = config or DetectorConfig()
        path = self.config.cascade
        if not os.path.isabs(path) and not os.path.exists(path):
            if not hasattr(cv2, "data"):
                raise ModelError(
                    "this OpenCV has no cv2.data.haarcascades (opencv 5.x?); pass a cascade path"
                )
            path = os.path.join(cv2.data.haarcascades, path)
        self.cascade = cv2.CascadeClassifier(path)
        if self.cascade.empty():
            raise ModelError(f"face cascade {path!r}: cannot be loaded")

    def __call__(self, grey: np.ndarray) -> list[Box]:
        """Face boxes (x, y, w, h) in ``grey``'s pixels, largest first."""
        import cv2

        cfg = self.config
        h, w = grey.shape[:2]
        factor = w // cfg.detect_width if cfg.detect_width else 1
        scale = 1.0
        small = grey
        if factor > 1:  # whole factors keep INTER_AREA an exact block average (640x480 -> 320x240)
            scale = 1.0 / factor
            small = cv2.resize(grey, (w // factor, max(1, h // factor)), interpolation=cv2.INTER_AREA)
        min_side = max(1, round(cfg.min_size * scale))
        found = self.cascade.detectMultiScale(
            small, scaleFactor=cfg.scale_factor, minNeighbors=cfg.min_neighbors, minSize=(min_side, min_side)
        )
        boxes: list[Box] = []
        for x, y, bw, bh in found if len(found) else []:
            x0, y0 = round(x / scale), round(y / scale)
            x1, y1 = min(w, round((x + bw) / scale)), min(h, round((y + bh) / scale))
            boxes.append((x0, y0, x1 - x0, y1 - y0))
        boxes.sort(key=lambda b: b[2] * b[3], reverse=True)
        return boxes
