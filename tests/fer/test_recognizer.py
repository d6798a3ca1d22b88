"""The recogniser on the bundled photographs, on frames in every encoding, and with a made-up model."""

from __future__ import annotations

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from ferhal import Expression, ModelError
from ferhal.fer import ImageError, Recognizer, load_model
from ferhal.fer.images import from_frame, to_image
from ferhal.protocol import Encoding, FrameMessage, now_us


@pytest.fixture(scope="module")
def rec() -> Recognizer:
    return Recognizer.load("default")


def _photo(faces_dir, name):
    img = cv2.imread(str(faces_dir / name), cv2.IMREAD_COLOR)
    assert img is not None, name
    return img


def letterbox(img: np.ndarray, w: int, h: int) -> np.ndarray:
    """The photo scaled to fit a w x h camera frame, centred on black."""
    s = min(w / img.shape[1], h / img.shape[0])
    small = cv2.resize(img, (round(img.shape[1] * s), round(img.shape[0] * s)), interpolation=cv2.INTER_AREA)
    out = np.zeros((h, w, 3), np.uint8)
    y, x = (h - small.shape[0]) // 2, (w - small.shape[1]) // 2
    out[y : y + small.shape[0], x : x + small.shape[1]] = small
    return out


def test_astronaut_is_happy(rec, faces_dir):
    faces = rec(_photo(faces_dir, "astronaut.png"))
    assert len(faces) == 1
    f = faces[0]
    assert f.category == Expression.HAPPY and f.confidence > 0.9
    assert len(f.scores) == 8 and f.scores[Expression.CONTEMPT] == 0.0
    assert sum(f.scores) == pytest.approx(1.0, abs=1e-4)
    x, y, w, h = f.box
    assert 150 < x + w / 2 < 300 and 40 < y + h / 2 < 200  # Eileen Collins' face, upper middle of the picture
    assert f.votes is None and f.valence is None


def test_grace_hopper_is_neutral(rec, faces_dir):
    faces = rec(_photo(faces_dir, "grace_hopper.jpg"))
    assert [f.category for f in faces] == [Expression.NEUTRAL]
    assert faces[0].confidence > 0.5


@pytest.mark.parametrize(
    "encoding", [Encoding.JPEG, Encoding.PNG, Encoding.BGR8, Encoding.RGB8, Encoding.MONO8]
)
def test_frames_in_every_encoding_at_640x480(rec, faces_dir, encoding):
    img = letterbox(_photo(faces_dir, "astronaut.png"), 640, 480)
    if encoding == Encoding.JPEG:
        data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
    elif encoding == Encoding.PNG:
        data = cv2.imencode(".png", img)[1].tobytes()
    elif encoding == Encoding.BGR8:
        data = img.tobytes()
    elif encoding == Encoding.RGB8:
        data = cv2.cvtColor(img, cv2.COLOR_BGR2RGB).tobytes()
    else:
        data = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).tobytes()
    msg = FrameMessage(
        source="cam0", seq=1, stamp=now_us(), width=640, height=480, encoding=encoding, data=data
    )
    faces = rec(msg)
    assert [f.category for f in faces] == [Expression.HAPPY]
    x, y, w, h = faces[0].box
    assert 0 <= x and x + w <= 640 and 0 <= y and y + h <= 480 and w >= 60


def test_raw_frames_are_viewed_not_copied():
    data = bytes(range(256)) * 36  # 64 x 48 x 3 bytes
    msg = FrameMessage(source="cam0", width=64, height=48, encoding=Encoding.BGR8, data=data)
    img = from_frame(msg)
    assert img.pixels.shape == (48, 64, 3) and img.order == "bgr"
    assert np.shares_memory(img.pixels, np.frombuffer(msg.data, np.uint8))


class _Frame:
    """Frame-shaped but not validated, to reach the decoder with what a FrameMessage would refuse."""

    def __init__(self, width, height, encoding, data):
        self.width, self.height, self.encoding, self.data = width, height, encoding, data
        self.seq, self.stamp, self.source = 0, now_us(), "bad"


def test_bad_frames_are_clear_errors(rec, faces_dir):
    jpeg = cv2.imencode(".jpg", _photo(faces_dir, "astronaut.png"))[1].tobytes()
    corrupt = FrameMessage(source="cam0", width=512, height=512, encoding=Encoding.JPEG, data=jpeg[:200])
    with pytest.raises(ImageError, match="do not decode as jpeg"):
        rec(corrupt)
    with pytest.raises(ImageError, match="decodes to 512x512 but width x height say 320x240"):
        rec(FrameMessage(source="cam0", width=320, height=240, encoding=Encoding.JPEG, data=jpeg))
    with pytest.raises(ImageError, match="empty"):
        rec(_Frame(320, 240, Encoding.JPEG, b""))
    with pytest.raises(ImageError, match=r"100 bytes, but 320x240x3 = 230400"):
        rec(_Frame(320, 240, Encoding.BGR8, b"\0" * 100))
    with pytest.raises(ImageError, match="empty"):
        to_image(np.zeros((0, 10, 3), np.uint8))
    with pytest.raises(ImageError, match="expected a numpy array or a FrameMessage"):
        rec("not an image")


def test_blank_frame_has_no_faces(rec):
    assert rec(np.zeros((240, 320, 3), np.uint8)) == []


def _tiny_model(path, props):
    """A made-up FER model: NHWC rgb 32x32 in, the three channel means out as logits."""
    x = helper.make_tensor_value_info("pixels", TensorProto.FLOAT, ["N", 32, 32, 3])
    y = helper.make_tensor_value_info("s", TensorProto.FLOAT, ["N", 3])
    axes = helper.make_tensor("axes", TensorProto.INT64, [2], [1, 2])
    node = helper.make_node("ReduceMean", ["pixels", "axes"], ["s"], keepdims=0)
    graph = helper.make_graph([node], "tiny", [x], [y], initializer=[axes])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 8
    helper.set_model_props(model, props)
    onnx.save(model, str(path))
    return path


TINY = {
    "ferhal.format": "1",
    "ferhal.name": "tiny",
    "ferhal.labels": "r,g,b",
    "ferhal.categories": "happy,sad,anger",
    "ferhal.input_size": "32x32",
    "ferhal.color": "rgb",
    "ferhal.layout": "nhwc",
    "ferhal.scale": "x/255",
    "ferhal.scores": "s",
    "ferhal.scores_kind": "logits",
}


def test_any_model_with_metadata_runs(tmp_path):
    rec = Recognizer.load(_tiny_model(tmp_path / "tiny.onnx", TINY))
    img = np.zeros((200, 200, 3), np.uint8)
    img[:, :, 2] = 255  # pure red in BGR
    (face,) = rec.classify(img, [(50, 50, 100, 100)])
    e = np.exp([1.0, 0.0, 0.0])
    p = e / e.sum()
    assert face.category == Expression.HAPPY
    assert face.confidence == pytest.approx(p[0], abs=1e-5)
    assert face.scores[Expression.SAD] == pytest.approx(p[1], abs=1e-5)
    assert face.scores[Expression.ANGER] == pytest.approx(p[2], abs=1e-5)
    assert face.scores[Expression.NEUTRAL] == 0.0 and face.box == (50, 50, 100, 100)


def test_model_without_metadata_is_a_model_error(tmp_path):
    with pytest.raises(
        ModelError, match=r"no ferhal metadata \(metadata_props key 'ferhal.format' is missing\)"
    ):
        load_model(_tiny_model(tmp_path / "bare.onnx", {}))


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("ferhal.color", "cmyk", "ferhal.color='cmyk': must be one of grey, bgr, rgb"),
        ("ferhal.categories", "happy,sad", "ferhal.categories has 2 entries but ferhal.labels has 3"),
        ("ferhal.categories", "happy,sad,bored", "unknown expression 'bored'"),
        ("ferhal.scale", "x*x/255", "ferhal.scale='x\\*x/255': x\\*x is not affine"),
        ("ferhal.scores", "nope", "ferhal.scores='nope' is not an output of the graph"),
        ("ferhal.input_size", "64x64", "has shape .* but the metadata says nhwc \\[64, 64, 3\\]"),
    ],
)
def test_bad_metadata_is_a_model_error(tmp_path, key, value, match):
    with pytest.raises(ModelError, match=match):
        load_model(_tiny_model(tmp_path / "m.onnx", {**TINY, key: value}))


def test_not_onnx_is_a_model_error(tmp_path):
    (tmp_path / "x.onnx").write_bytes(b"garbage")
    with pytest.raises(ModelError, match="onnxruntime cannot load it"):
        load_model(tmp_path / "x.onnx")
    with pytest.raises(ModelError, match="no such file"):
        load_model(tmp_path / "missing.onnx")


def test_threads_option(tmp_path):
    m = load_model("default", threads=2)
    assert m.info.name == "mini-xception"
    with pytest.raises(ModelError, match="threads=0"):
        load_model("default", threads=0)
