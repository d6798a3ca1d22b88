"""ferhal-fer warns once when N frames in a row hold no face, and again only after a face was seen
(issue 11 §4: a folder of portraits stretched out of shape gave "frames 8, no face 8" in silence)."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from ferhal.fer import Recognizer
from ferhal.fer.node import FerNode, build_parser
from ferhal.protocol import Encoding, FrameMessage, now_us


def _jpeg_frame(img: np.ndarray, seq: int) -> FrameMessage:
    data = cv2.imencode(".jpg", img)[1].tobytes()
    return FrameMessage(source="cam0", seq=seq, stamp=now_us(), width=img.shape[1], height=img.shape[0],
                        encoding=Encoding.JPEG, data=data)


def _warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING and "no face" in r.getMessage()]


def test_warns_once_per_run_of_faceless_frames(faces_dir, caplog) -> None:
    node = FerNode(Recognizer.load("default"), no_face_warning=5)
    blank = np.full((240, 320, 3), 90, np.uint8)
    face = cv2.imread(str(faces_dir / "astronaut.png"))
    caplog.set_level(logging.WARNING, logger="ferhal.fer")
    seq = 0
    for _ in range(4):
        assert node.process(_jpeg_frame(blank, seq)) is None
        seq += 1
    assert _warnings(caplog) == []
    for _ in range(12):  # the 5th faceless frame warns; the rest of this run does not
        node.process(_jpeg_frame(blank, seq))
        seq += 1
    assert len(_warnings(caplog)) == 1
    assert "5 frames in a row" in _warnings(caplog)[0] and "cam0" in _warnings(caplog)[0]
    assert node.process(_jpeg_frame(face, seq)) is not None  # a face ends the run
    for _ in range(5):
        seq += 1
        node.process(_jpeg_frame(blank, seq))
    assert len(_warnings(caplog)) == 2


def test_zero_turns_it_off_and_the_default_is_documented(caplog) -> None:
    node = FerNode(Recognizer.load("default"), no_face_warning=0)
    caplog.set_level(logging.WARNING, logger="ferhal.fer")
    for seq in range(40):
        node.process(_jpeg_frame(np.full((240, 320, 3), 90, np.uint8), seq))
    assert _warnings(caplog) == []
    assert build_parser().parse_args([]).no_face_warning == 30
    assert "default 30" in build_parser().format_help()
