"""The recogniser: image -> faces -> one batched model run -> a FaceResult per face. No bus needed."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ferhal.protocol.categories import Expression

from .crop import eye_angle, prepare
from .detect import Box, DetectorConfig, FaceDetector
from .ensemble import category_matrix, decide
from .images import DEFAULT_MAX_PIXELS, Image, to_image
from .model import Model, load_model


@dataclass(frozen=True)
class FaceResult:
    """One face: its category, confidence, 8 scores (ferhal's order), box (x, y, w, h); votes and affect
    for ensemble models."""

    category: Expression
    confidence: float
    scores: tuple[float, ...]
    box: Box
    votes: tuple[int, ...] | None = None
    valence: float | None = None
    arousal: float | None = None


@dataclass
class StageTimes:
    """Seconds spent in each stage of the last call (for status and the benchmark)."""

    decode: float = 0.0
    detect: float = 0.0
    infer: float = 0.0
    faces: int = 0
    extra: dict[str, float] = field(default_factory=dict)


class Recognizer:
    """Detects faces and classifies their expressions with an ONNX FER model."""

    def __init__(self, model: Model, detector: FaceDetector | None = None, align: bool = True) -> None:
        self.model = model
        self.detector = detector or FaceDetector()
        # turn crops so the eyes are level when the detector gives landmarks (YuNet) and the face is tilted
        # 3 degrees or more: it keeps turned faces right (bench/RESULTS.md, fer accuracy)
        self.align = align
        self._matrix = category_matrix(model.info)
        self.times = StageTimes()
        #: frames over this many pixels are refused before decoding (``--max-pixels``)
        self.max_pixels = DEFAULT_MAX_PIXELS

    @classmethod
    def load(
        cls,
        model: str | Path = "default",
        threads: int = 1,
        detector: DetectorConfig | None = None,
        align: bool = True,
    ) -> Recognizer:
        """Open a model (``"default"`` = the shipped mini-Xception) with ``threads`` intra-op threads and the
        detector ``detector`` says (default: the shipped YuNet)."""
        return cls(load_model(model, threads=threads), FaceDetector(detector), align=align)

    def __call__(self, image: Any) -> list[FaceResult]:
        """Faces in ``image`` (BGR array or FrameMessage), largest first; ImageError if it cannot be read."""
        t0 = time.perf_counter()
        img = to_image(image, self.max_pixels)
        grey = img.grey() if self.detector.wants == "grey" or self.model.info.color == "grey" else None
        t1 = time.perf_counter()
        found = self.detector.detect(_bgr(img) if self.detector.wants == "bgr" or grey is None else grey)
        boxes = [d.box for d in found]
        angles = None
        if self.align and any(d.landmarks for d in found):
            angles = [_level(d.landmarks) for d in found]
        t2 = time.perf_counter()
        results = self.classify(img, boxes, grey, angles)
        t3 = time.perf_counter()
        self.times = StageTimes(decode=t1 - t0, detect=t2 - t1, infer=t3 - t2, faces=len(results))
        return results

    def classify(
        self, image: Any, boxes: list[Box], grey: Any = None, angles: list[float] | None = None
    ) -> list[FaceResult]:
        """Classify given face boxes in one batched model run (``angles``: degrees to turn each crop upright)."""
        img = to_image(image, self.max_pixels)
        if not boxes:
            return []
        if grey is None and self.model.info.color == "grey":
            grey = img.grey()
        batch, kept = prepare(img, boxes, self.model.info, grey, angles)
        if not kept:
            return []
        out = self.model.run(batch)
        results = []
        for row, i in enumerate(kept):
            d = decide(
                out.scores[row],
                None if out.affect is None else out.affect[row],
                self.model.info,
                self._matrix,
            )
            results.append(
                FaceResult(d.category, d.confidence, d.scores, boxes[i], d.votes, d.valence, d.arousal)
            )
        return results


def _bgr(img: Image) -> Any:
    """BGR pixels for a detector that wants colour (grey is expanded, RGB swapped)."""
    import cv2

    if img.order == "bgr":
        return img.pixels
    return cv2.cvtColor(img.pixels, cv2.COLOR_GRAY2BGR if img.order == "grey" else cv2.COLOR_RGB2BGR)


def _level(landmarks: tuple[tuple[float, float], ...], below: float = 3.0) -> float:
    """The angle that levels the eyes, or 0 (the plain crop) when it is under ``below`` degrees or unknown."""
    if len(landmarks) < 2:
        return 0.0
    a = eye_angle(landmarks)
    return a if abs(a) >= below else 0.0
