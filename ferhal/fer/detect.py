"""Face detection (YuNet CNN by default, Haar cascade, or none), on a downscaled copy for speed, boxes back
in image pixels."""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from ferhal.errors import ConfigError, ModelError

Box = tuple[int, int, int, int]  # x, y, w, h
Point = tuple[float, float]

DETECTORS = ("yunet", "haar", "none")
YUNET_MODEL = "face_detection_yunet_2023mar.onnx"
MIN_YUNET_SIDE = 20  # pixels of the copy YuNet runs on; smaller images hold no face it can find


@dataclass(frozen=True)
class Detection:
    """One face: its box, YuNet's five landmarks (right eye, left eye, nose, right and left mouth corner;
    empty for Haar and none) and its score."""

    box: Box
    landmarks: tuple[Point, ...] = ()
    score: float = 1.0


@dataclass(frozen=True)
class DetectorConfig:
    """Which detector and its settings; Haar's are the reference run's (docs/HARDWARE.md §4)."""

    kind: str = "yunet"
    cascade: str = "haarcascade_frontalface_default.xml"
    scale_factor: float = 1.2
    min_neighbors: int = 9
    min_size: int = 60  # Haar: pixels of the original image
    yunet_model: str = ""  # "" = the shipped YuNet
    score_threshold: float = 0.6  # YuNet: a face's score must reach this
    nms_threshold: float = 0.3
    top_k: int = 50
    # detect on a copy shrunk by the largest whole factor that keeps it at least this wide; 0 = full size
    detect_width: int = 320

    def __post_init__(self) -> None:
        if self.kind not in DETECTORS:
            raise ConfigError(f"detector={self.kind!r}: must be one of {', '.join(DETECTORS)}")
        if self.scale_factor <= 1.0:
            raise ConfigError(f"scale_factor={self.scale_factor}: must be > 1")
        if self.min_neighbors < 0 or self.min_size < 1 or self.detect_width < 0:
            raise ConfigError(
                f"min_neighbors={self.min_neighbors}, min_size={self.min_size}, "
                f"detect_width={self.detect_width}: must be >= 0, >= 1, >= 0"
            )
        if not 0.0 < self.score_threshold <= 1.0 or not 0.0 < self.nms_threshold <= 1.0 or self.top_k < 1:
            raise ConfigError(
                f"score_threshold={self.score_threshold}, nms_threshold={self.nms_threshold}, "
                f"top_k={self.top_k}: must be in (0, 1], (0, 1], >= 1"
            )


def yunet_model_path() -> Path:
    """The YuNet ONNX file shipped with ferhal (MIT, Shiqi Yu; see ferhal/fer/models/README.md)."""
    return Path(str(resources.files("ferhal.fer").joinpath("models", YUNET_MODEL)))


def _shrink(pixels: np.ndarray, detect_width: int) -> tuple[np.ndarray, int]:
    """The copy to detect on and its whole shrink factor (whole factors keep INTER_AREA a block average)."""
    import cv2

    h, w = pixels.shape[:2]
    factor = w // detect_width if detect_width else 1
    if factor <= 1:
        return pixels, 1
    return cv2.resize(pixels, (w // factor, max(1, h // factor)), interpolation=cv2.INTER_AREA), factor


def _clip_box(x0: float, y0: float, x1: float, y1: float, w: int, h: int) -> Box | None:
    """A box from corners, clipped to the image; None if nothing of it is inside."""
    ix0, iy0 = max(0, round(x0)), max(0, round(y0))
    ix1, iy1 = min(w, round(x1)), min(h, round(y1))
    if ix1 <= ix0 or iy1 <= iy0:
        return None
    return ix0, iy0, ix1 - ix0, iy1 - iy0


class HaarDetector:
    """OpenCV's Haar cascade on the grey image: fast to load, misses small, turned and dim faces."""

    wants = "grey"

    def __init__(self, config: DetectorConfig) -> None:
        import os

        import cv2

        self.config = config
        path = config.cascade
        if not os.path.isabs(path) and not os.path.exists(path):
            if not hasattr(cv2, "data"):
                raise ModelError("this OpenCV has no cv2.data.haarcascades (opencv 5.x?); pass a cascade path")
            path = os.path.join(cv2.data.haarcascades, path)
        self.cascade = cv2.CascadeClassifier(path)
        if self.cascade.empty():
            raise ModelError(f"face cascade {path!r}: cannot be loaded")

    def detect(self, pixels: np.ndarray) -> list[Detection]:
        """Faces in a grey (or BGR) image."""
        import cv2

        grey = pixels if pixels.ndim == 2 else cv2.cvtColor(pixels, cv2.COLOR_BGR2GRAY)
        cfg = self.config
        h, w = grey.shape[:2]
        small, factor = _shrink(grey, cfg.detect_width)
        min_side = max(1, round(cfg.min_size / factor))
        found = self.cascade.detectMultiScale(
            small, scaleFactor=cfg.scale_factor, minNeighbors=cfg.min_neighbors, minSize=(min_side, min_side)
        )
        out = []
        for x, y, bw, bh in found if len(found) else []:
            box = _clip_box(x * factor, y * factor, (x + bw) * factor, (y + bh) * factor, w, h)
            if box:
                out.append(Detection(box))
        return out


class YuNetDetector:
    """YuNet (a small CNN, OpenCV's cv2.FaceDetectorYN) on the BGR image: boxes, five landmarks, scores."""

    wants = "bgr"

    def __init__(self, config: DetectorConfig) -> None:
        import cv2

        self.config = config
        path = Path(config.yunet_model) if config.yunet_model else yunet_model_path()
        if not path.is_file():
            raise ModelError(f"YuNet model {str(path)!r}: no such file")
        if not hasattr(cv2, "FaceDetectorYN"):
            raise ModelError("this OpenCV has no cv2.FaceDetectorYN (needs 4.8+); use --detector haar")
        try:
            self.net = cv2.FaceDetectorYN.create(
                str(path), "", (320, 240), config.score_threshold, config.nms_threshold, config.top_k
            )
        except cv2.error as exc:
            raise ModelError(f"YuNet model {str(path)!r}: OpenCV cannot load it ({exc})") from None
        self._size = (320, 240)

    def detect(self, pixels: np.ndarray) -> list[Detection]:
        """Faces in a BGR (or grey) image."""
        import cv2

        bgr = pixels if pixels.ndim == 3 else cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR)
        h, w = bgr.shape[:2]
        small, f = _shrink(bgr, self.config.detect_width)
        if min(small.shape[:2]) < MIN_YUNET_SIDE:  # no face fits; YuNet gives inf/NaN boxes on such slivers
            return []
        size = (small.shape[1], small.shape[0])
        try:
            if size != self._size:
                self.net.setInputSize(size)
                self._size = size
            _, rows = self.net.detect(small)
        except cv2.error as exc:  # a frame OpenCV's network cannot take: the frame is bad, not the node
            from .images import ImageError

            last = str(exc).strip().splitlines()[-1] if str(exc).strip() else "cv2.error"
            raise ImageError(f"image {w}x{h}: YuNet face detection refused it: {last}") from None
        out = []
        for r in rows if rows is not None else []:
            if not np.isfinite(r).all():
                continue
            box = _clip_box(r[0] * f, r[1] * f, (r[0] + r[2]) * f, (r[1] + r[3]) * f, w, h)
            if box:
                marks = tuple((float(r[4 + 2 * i] * f), float(r[5 + 2 * i] * f)) for i in range(5))
                out.append(Detection(box, marks, float(r[14])))
        return out


class NoDetector:
    """No detection: the whole image is the face (for pre-cropped faces)."""

    wants = "grey"

    def __init__(self, config: DetectorConfig) -> None:
        self.config = config

    def detect(self, pixels: np.ndarray) -> list[Detection]:
        """One detection covering the whole image."""
        return [Detection((0, 0, int(pixels.shape[1]), int(pixels.shape[0])))]


class FaceDetector:
    """The detector the config names; ``detect`` gives Detections, calling it gives boxes, largest first."""

    def __init__(self, config: DetectorConfig | None = None) -> None:
        self.config = config or DetectorConfig()
        kinds: dict[str, type[YuNetDetector | HaarDetector | NoDetector]] = {
            "yunet": YuNetDetector,
            "haar": HaarDetector,
            "none": NoDetector,
        }
        self.impl = kinds[self.config.kind](self.config)
        self.wants = self.impl.wants

    @property
    def kind(self) -> str:
        return self.config.kind

    def detect(self, pixels: np.ndarray) -> list[Detection]:
        """Faces in ``pixels`` (grey or BGR), largest first."""
        found = self.impl.detect(pixels)
        found.sort(key=lambda d: d.box[2] * d.box[3], reverse=True)
        return found

    def __call__(self, pixels: np.ndarray) -> list[Box]:
        """Face boxes (x, y, w, h) in the image's pixels, largest first."""
        return [d.box for d in self.detect(pixels)]
