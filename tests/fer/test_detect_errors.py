"""Face detectors: settings and model files they refuse (one line each), frames YuNet refuses, and the rows of
YuNet's output that are not faces in the image (non-finite, wholly outside) being dropped."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ferhal.errors import ConfigError, ModelError
from ferhal.fer.detect import DetectorConfig, FaceDetector
from ferhal.fer.images import ImageError


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"scale_factor": 1.0}, "scale_factor=1.0: must be > 1"),
    ({"score_threshold": 0.0}, "score_threshold=0.0, nms_threshold=0.3, top_k=50: must be in (0, 1], (0, 1], >= 1"),
    ({"top_k": 0}, "score_threshold=0.6, nms_threshold=0.3, top_k=0: must be in (0, 1], (0, 1], >= 1"),
    ({"kind": "dlib"}, "detector='dlib': must be one of yunet, haar, none"),
])
def test_bad_settings_are_config_errors(kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as exc:
        DetectorConfig(**kwargs)  # type: ignore[arg-type]
    assert str(exc.value) == message


def test_a_cascade_that_cannot_be_loaded_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "none.xml"
    with pytest.raises(ModelError) as exc:
        FaceDetector(DetectorConfig(kind="haar", cascade=str(missing)))
    assert str(exc.value) == f"face cascade {str(missing)!r}: cannot be loaded"
    with pytest.raises(ModelError) as exc:  # a bare name is looked for among OpenCV's own cascades
        FaceDetector(DetectorConfig(kind="haar", cascade="no_such_cascade.xml"))
    assert str(exc.value).startswith("face cascade '") and "no_such_cascade.xml': cannot be loaded" in str(exc.value)
    assert cv2.data.haarcascades in str(exc.value)


def test_an_opencv_without_bundled_cascades_asks_for_a_path(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delattr(cv2, "data")
    with pytest.raises(ModelError) as exc:
        FaceDetector(DetectorConfig(kind="haar"))
    assert str(exc.value) == "this OpenCV has no cv2.data.haarcascades (opencv 5.x?); pass a cascade path"


def test_yunet_model_files_that_are_missing_or_broken_are_named(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    missing = tmp_path / "yunet.onnx"
    with pytest.raises(ModelError) as exc:
        FaceDetector(DetectorConfig(yunet_model=str(missing)))
    assert str(exc.value) == f"YuNet model {str(missing)!r}: no such file"
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"this is no ONNX model")
    with pytest.raises(ModelError) as exc:
        FaceDetector(DetectorConfig(yunet_model=str(broken)))
    assert str(exc.value).startswith(f"YuNet model {str(broken)!r}: OpenCV cannot load it (")
    monkeypatch.delattr(cv2, "FaceDetectorYN")
    with pytest.raises(ModelError) as exc:
        FaceDetector(DetectorConfig())
    assert str(exc.value) == "this OpenCV has no cv2.FaceDetectorYN (needs 4.8+); use --detector haar"


def test_a_frame_yunet_cannot_take_is_an_image_error() -> None:
    det = FaceDetector(DetectorConfig(detect_width=0))
    assert det(np.zeros((240, 320, 3), np.uint8)) == []  # positive control: a BGR frame is taken
    with pytest.raises(ImageError) as exc:
        det(np.zeros((240, 320, 4), np.uint8))  # four channels: not what the network takes
    assert str(exc.value).startswith("image 320x240: YuNet face detection refused it: ")
    assert "\n" not in str(exc.value)


class _Rows:
    """Stands in for cv2.FaceDetectorYN: returns the given rows (x, y, w, h, 5 landmarks, score)."""

    def __init__(self, rows: np.ndarray) -> None:
        self.rows = rows

    def setInputSize(self, size: tuple[int, int]) -> None:  # noqa: N802 (OpenCV's name)
        pass

    def detect(self, img: np.ndarray) -> tuple[int, np.ndarray]:
        return 1, self.rows


def _row(x: float, y: float, w: float, h: float, score: float) -> list[float]:
    return [x, y, w, h, *([x + 1, y + 1] * 5), score]


def test_yunet_rows_that_are_not_faces_in_the_image_are_dropped_and_boxes_are_clipped() -> None:
    det = FaceDetector(DetectorConfig(detect_width=0))
    rows = np.array([_row(np.nan, 0, 10, 10, 0.9),       # non-finite: YuNet on a sliver
                     _row(400, 300, 50, 50, 0.8),         # wholly outside the 320x240 image
                     _row(300, 200, 40, 60, 0.7),         # partly outside: clipped to 20x40
                     _row(10, 20, 100, 120, 0.95)], np.float32)
    det.impl.net = _Rows(rows)  # type: ignore[union-attr]
    found = det.detect(np.zeros((240, 320, 3), np.uint8))
    assert [d.box for d in found] == [(10, 20, 100, 120), (300, 200, 20, 40)]  # largest first
    assert found[0].score == pytest.approx(0.95) and found[0].landmarks[0] == (11.0, 21.0)
    det.impl.net = _Rows(None)  # type: ignore[union-attr,arg-type]
    assert det(np.zeros((240, 320, 3), np.uint8)) == []


def test_no_detector_gives_the_whole_image_as_the_face() -> None:
    det = FaceDetector(DetectorConfig(kind="none"))
    assert det.kind == "none" and det.wants == "grey"
    assert det(np.zeros((48, 64), np.uint8)) == [(0, 0, 64, 48)]
