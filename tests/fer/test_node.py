"""FerNode.process: frames in, smoothed expression messages out; bad frames are logged, counted, survived."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from ferhal import Expression
from ferhal.fer import Recognizer
from ferhal.fer.node import FerNode
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, ProtocolError, decode, encode, now_us


@pytest.fixture(scope="module")
def recognizer() -> Recognizer:
    return Recognizer.load("default")


@pytest.fixture(scope="module")
def jpegs(faces_dir):
    out = {}
    for name in ("astronaut.png", "grace_hopper.jpg"):
        img = cv2.imread(str(faces_dir / name))
        out[name.split(".")[0]] = (
            img,
            cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes(),
        )
    return out


def _frame(img, data, seq, encoding=Encoding.JPEG):
    return FrameMessage(
        source="cam0",
        seq=seq,
        stamp=now_us() - 5000,
        width=img.shape[1],
        height=img.shape[0],
        encoding=encoding,
        data=data,
    )


def test_process_smooths_and_carries_frame_identity(recognizer, jpegs):
    node = FerNode(recognizer, source="esr9")
    img, data = jpegs["astronaut"]
    msgs = [node.process(_frame(img, data, seq)) for seq in (100, 101, 102)]
    assert all(isinstance(m, ExpressionMessage) for m in msgs)
    assert [m.raw for m in msgs] == [Expression.HAPPY] * 3
    # one or two Happy frames are not yet a mode of 3: the filter falls back to Neutral
    assert [m.category for m in msgs] == [Expression.NEUTRAL, Expression.NEUTRAL, Expression.HAPPY]
    last = msgs[-1]
    assert last.frame == 102 and last.source == "esr9" and [m.seq for m in msgs] == [0, 1, 2]
    assert last.face is not None and last.face[2] >= 60
    assert last.scores is not None and last.scores[Expression.CONTEMPT] == 0.0
    assert last.confidence > 0.9
    assert decode(encode(last)) == last
    assert node.latency_ms >= 5.0  # stamps are the frames' capture times, 5 ms in the past


def test_stamp_is_the_frames_stamp(recognizer, jpegs):
    node = FerNode(recognizer)
    img, data = jpegs["grace_hopper"]
    frame = _frame(img, data, 7)
    msg = node.process(frame)
    assert msg.stamp == frame.stamp and msg.raw == Expression.NEUTRAL and msg.category == Expression.NEUTRAL


class _Frame:
    """Frame-shaped but unvalidated: what a FrameMessage refuses to be, to reach process() anyway."""

    def __init__(self, width, height, encoding, data, seq=0):
        self.width, self.height, self.encoding, self.data = width, height, encoding, data
        self.seq, self.stamp, self.source = seq, now_us(), "cam0"


def test_bad_frames_do_not_stop_process(recognizer, jpegs, caplog):
    node = FerNode(recognizer)
    img, data = jpegs["astronaut"]
    caplog.set_level(logging.WARNING, "ferhal.fer")
    assert node.process(_frame(img, data[: len(data) // 3], 1)) is None  # corrupt (truncated) JPEG
    assert node.process(_Frame(320, 240, Encoding.JPEG, b"", 2)) is None  # empty frame
    assert node.process(_Frame(320, 240, Encoding.BGR8, b"\x00" * 1000, 3)) is None  # wrong raw size
    assert node.process(object()) is None  # not a frame at all
    assert sum(node.errors.values()) == 4 and node.errors["ImageError"] == 4
    assert "do not decode as jpeg" in caplog.text and "230400" in caplog.text
    blank = np.zeros((240, 320, 3), np.uint8)
    assert node.process(_frame(blank, blank.tobytes(), 4, Encoding.BGR8)) is None  # a frame with no face
    assert node.no_face == 1
    ok = node.process(_frame(img, img.tobytes(), 5, Encoding.BGR8))  # and the next good frame still works
    assert ok is not None and ok.raw == Expression.HAPPY and ok.frame == 5
    assert "errors 4" in node.status_detail()


def test_protocol_refuses_the_wrong_raw_size_at_construction():
    with pytest.raises(ProtocolError, match="needs exactly 230400"):
        FrameMessage(source="cam0", width=320, height=240, encoding=Encoding.BGR8, data=b"\x00" * 1000)
    with pytest.raises(ProtocolError, match="empty"):
        FrameMessage(source="cam0", width=320, height=240, encoding=Encoding.JPEG, data=b"")


def test_track_center_picks_the_face_nearest_the_middle(jpegs):
    """The astronaut (larger face) on the left, Grace Hopper (smaller face) in the middle."""
    from ferhal.fer import DetectorConfig

    rec = Recognizer.load("default", detector=DetectorConfig(detect_width=0))
    a, _ = jpegs["astronaut"]
    g = cv2.resize(jpegs["grace_hopper"][0], (200, 234))
    canvas = np.zeros((600, 1200, 3), np.uint8)
    canvas[:512, :512] = a
    canvas[183:417, 500:700] = g
    frame = _frame(canvas, canvas.tobytes(), 9, Encoding.BGR8)
    faces = rec(frame)
    assert len(faces) == 2 and faces[0].box[2] > faces[1].box[2]
    largest = FerNode(rec, track="largest").process(frame)
    center = FerNode(rec, track="center").process(frame)
    assert largest.raw == Expression.HAPPY and largest.face == faces[0].box
    assert center.raw == Expression.NEUTRAL and center.face == faces[1].box


def _png_header(width: int, height: int) -> bytes:
    """A PNG whose IHDR claims width x height (its pixel data is a few bytes: a decompression-bomb shape)."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack("!I", len(body)) + kind + body + struct.pack("!I", zlib.crc32(kind + body))

    ihdr = struct.pack("!IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 16)) + chunk(b"IEND", b"")


def test_an_image_larger_than_declared_is_refused_before_decoding(recognizer, jpegs):
    # a 70-byte PNG claiming 50000x50000 made cv2.imdecode raise cv2.error, which ended ferhal-fer
    node = FerNode(recognizer)
    huge = FrameMessage(source="cam0", width=320, height=240, encoding=Encoding.PNG, data=_png_header(50000, 50000))
    assert node.process(huge) is None
    bigger = FrameMessage(source="cam0", width=320, height=240, encoding=Encoding.PNG, data=_png_header(4000, 4000))
    assert node.process(bigger) is None
    assert node.errors["ImageError"] == 2
    from ferhal.fer.images import ImageError, from_frame

    with pytest.raises(ImageError, match=r"decodes to 4000x4000 but width x height say 320x240 \(from the png header"):
        from_frame(bigger)
    img, data = jpegs["astronaut"]
    jpeg_lie = FrameMessage(source="cam0", width=img.shape[1] * 8, height=img.shape[0], encoding=Encoding.JPEG,
                            data=data)
    with pytest.raises(ImageError, match=rf"decodes to {img.shape[1]}x{img.shape[0]} .*jpeg header"):
        from_frame(jpeg_lie)
    assert node.process(_frame(img, data, 9)) is not None  # and good frames still work


def test_status_says_which_categories_the_model_can_never_output(recognizer, jpegs):
    """The default model has 7 classes, none of them Contempt (its descriptor's labels)."""
    node = FerNode(recognizer)
    img, data = jpegs["astronaut"]
    node.process(_frame(img, data, 1))
    assert node.status_detail().startswith("model mini-xception (never outputs contempt), ")


def test_an_eight_class_model_names_no_missing_category(recognizer):
    import dataclasses

    from ferhal.fer.node import model_summary

    info = dataclasses.replace(
        recognizer.model.info,
        labels=recognizer.model.info.labels + ("contempt",),
        categories=recognizer.model.info.categories + (Expression.CONTEMPT,),
        name="eight",
    )
    assert model_summary(info) == "eight"
