"""YuNet as the default detector, Haar and none on request; proportional crops and the old pixel metadata."""

from __future__ import annotations

import dataclasses
import hashlib
from importlib import resources

import cv2
import numpy as np
import pytest

from ferhal import ConfigError, Expression
from ferhal.fer import DetectorConfig, FaceDetector, Recognizer
from ferhal.fer.crop import crop_region, margin_region, prepare
from ferhal.fer.images import from_array
from ferhal.fer.metadata import ModelInfo

YUNET_SHA256 = "8f2383e4dd3cfbb4553ea8718107fc0423210dc964f9f4280604804ed2552fa4"  # shared/models/yunet/README.md


@pytest.fixture(scope="module")
def rec() -> Recognizer:
    return Recognizer.load("default")


def _photo(faces_dir, name):
    img = cv2.imread(str(faces_dir / name), cv2.IMREAD_COLOR)
    assert img is not None, name
    return img


def place(img: np.ndarray, frame: tuple[int, int], face_h: int, at: tuple[int, int]) -> np.ndarray:
    """The photo scaled to ``face_h`` pixels high, its top-left at ``at`` in a grey frame."""
    w, h = frame
    s = face_h / img.shape[0]
    small = cv2.resize(img, (max(1, round(img.shape[1] * s)), face_h), interpolation=cv2.INTER_AREA)
    out = np.full((h, w, 3), 96, np.uint8)
    x, y = at
    sub = small[: h - y, : w - x]
    out[y : y + sub.shape[0], x : x + sub.shape[1]] = sub
    return out


def test_yunet_is_the_default_and_ships_with_its_licence(rec):
    assert rec.detector.kind == "yunet"
    models = resources.files("ferhal.fer").joinpath("models")
    onnx_bytes = models.joinpath("face_detection_yunet_2023mar.onnx").read_bytes()
    assert hashlib.sha256(onnx_bytes).hexdigest() == YUNET_SHA256
    licence = models.joinpath("LICENSE-yunet").read_text("utf-8")
    assert "MIT License" in licence and "Shiqi Yu" in licence
    readme = models.joinpath("README.md").read_text("utf-8")
    assert YUNET_SHA256 in readme and "libfacedetection.train" in readme


def test_small_faces_in_a_camera_frame_are_found(rec, faces_dir):
    """The astronaut's whole photo 120 px high in 320x240: her face is about 25x30 px, below Haar's 60."""
    frame = place(_photo(faces_dir, "astronaut.png"), (320, 240), 120, (100, 60))
    faces = rec(frame)
    assert len(faces) == 1 and faces[0].category == Expression.HAPPY
    x, y, w, h = faces[0].box
    # the face in the photo is near (178..268, 63..176) of 512 px; scaled by 120/512 and moved by (100, 60)
    assert 130 < x + w / 2 < 160 and 75 < y + h / 2 < 105
    haar = Recognizer(rec.model, FaceDetector(DetectorConfig(kind="haar")))
    assert haar(frame) == []


def test_haar_is_still_there(faces_dir, rec):
    haar = Recognizer(rec.model, FaceDetector(DetectorConfig(kind="haar")))
    faces = haar(_photo(faces_dir, "astronaut.png"))
    assert haar.detector.kind == "haar" and [f.category for f in faces] == [Expression.HAPPY]


def test_detector_none_takes_the_whole_image_as_the_face(rec, faces_dir):
    face = _photo(faces_dir, "astronaut.png")[50:190, 160:285]  # a pre-cropped face, 125x140
    none = Recognizer(rec.model, FaceDetector(DetectorConfig(kind="none")))
    faces = none(face)
    assert [f.box for f in faces] == [(0, 0, 125, 140)] and faces[0].category == Expression.HAPPY


def test_a_frame_without_a_face_gives_no_face(rec):
    rng = np.random.default_rng(1)
    noise = cv2.GaussianBlur(rng.integers(0, 256, (240, 320, 3), dtype=np.uint8), (7, 7), 0)
    assert rec(noise) == [] and rec(np.zeros((240, 320, 3), np.uint8)) == []


def test_unknown_detector_is_a_config_error():
    with pytest.raises(ConfigError, match="detector='cnn': must be one of yunet, haar, none"):
        DetectorConfig(kind="cnn")


def test_yunet_gives_five_landmarks_inside_the_face(rec, faces_dir):
    det = rec.detector.detect(_photo(faces_dir, "grace_hopper.jpg"))
    assert len(det) == 1 and len(det[0].landmarks) == 5
    x, y, w, h = det[0].box
    (rex, rey), (lex, ley) = det[0].landmarks[:2]
    assert x < rex < lex < x + w and y < rey < y + h / 2 and abs(rey - ley) < h / 10  # eyes: upper half, level


# --- crops -----------------------------------------------------------------------------------------------


def test_shipped_model_describes_its_crop_as_fractions(rec):
    info = rec.model.info
    assert info.crop_margin == pytest.approx(0.15) and info.crop_square
    props = info.to_props()
    assert props["ferhal.crop_margin"] == "0.15" and "ferhal.crop_pad" not in props


def test_a_whole_image_box_is_exactly_the_training_preprocessing(rec, faces_dir):
    """mini-Xception's training preprocessing: grey, cv2.resize to 64x64, (x/255-0.5)*2 (its descriptor)."""
    face = _photo(faces_dir, "grace_hopper.jpg")[100:350, 170:370]  # 200x250, not square
    grey = cv2.cvtColor(face, cv2.COLOR_BGR2GRAY)
    x = (cv2.resize(grey, (64, 64)).astype(np.float32) / 255 - 0.5) * 2
    want = rec.model.session.run(None, {rec.model.input_name: x.reshape(1, 1, 64, 64)})[0][0]
    batch, kept = prepare(from_array(face), [(0, 0, 200, 250)], rec.model.info, grey)
    assert kept == [0] and batch.shape == (1, 1, 64, 64)
    # the same resized pixels: one grey level apart would be 2/255 = 0.0078; float rounding is < 1e-6
    np.testing.assert_allclose(batch[0, 0], x, rtol=0, atol=1e-6)
    got = rec.classify(face, [(0, 0, 200, 250)])[0]
    labels = ("angry", "disgust", "fear", "happy", "sad", "surprise", "neutral")
    order = [Expression.ANGER, Expression.DISGUST, Expression.FEAR, Expression.HAPPY, Expression.SAD,
             Expression.SURPRISE, Expression.NEUTRAL]
    assert rec.model.info.labels == labels
    np.testing.assert_allclose([got.scores[int(c)] for c in order], want, rtol=0, atol=1e-5)


def test_margin_is_a_fraction_of_the_box_and_clamped(rec):
    info = dataclasses.replace(rec.model.info, crop_margin=0.25, crop_square=False)
    assert margin_region((40, 40, 20, 20), info, 100, 100) == (35, 35, 65, 65)
    assert margin_region((40, 40, 200, 200), info, 1000, 1000) == (0, 0, 290, 290)
    assert margin_region((0, 0, 100, 100), info, 100, 100) == (0, 0, 100, 100)
    sq = dataclasses.replace(info, crop_square=True)
    assert margin_region((40, 30, 20, 40), sq, 100, 100) == (20, 20, 80, 80)


def test_a_face_crop_means_the_same_at_every_size(rec, faces_dir):
    """The same face at 1x and at 1/4 size, box scaled alike: the crops (and scores) agree."""
    big = cv2.cvtColor(_photo(faces_dir, "grace_hopper.jpg"), cv2.COLOR_BGR2GRAY)
    small = cv2.resize(big, (128, 150), interpolation=cv2.INTER_AREA)
    info = rec.model.info
    a, _ = prepare(from_array(big), [(180, 120, 172, 212)], info)
    b, _ = prepare(from_array(small), [(45, 30, 43, 53)], info)
    assert np.abs(a - b).mean() < 0.08  # of a range of 2


def test_old_pixel_metadata_still_crops_in_pixels(rec):
    props = rec.model.info.to_props()
    del props["ferhal.crop_margin"]
    props.update({"ferhal.crop_pad": "40", "ferhal.crop_grow": "10", "ferhal.crop_square": "1"})
    old = ModelInfo.from_props(props)
    assert old.crop_margin is None and (old.crop_pad, old.crop_grow) == (40, 10)
    assert crop_region((10, 20, 30, 30), old) == (0, 10, 50, 60)
    # a 20x20 box at the image's corner: grown by 10 px, reaching into the 40 px pad (filled with the
    # mean of the bottom two rows, 200), so the crop is 40x40 with the 10 px outside the image at 200
    img = np.zeros((100, 100), np.uint8)
    img[-2:] = 200
    img[0:20, 0:20] = 0
    batch, kept = prepare(from_array(img), [(0, 0, 20, 20)], old)
    assert kept == [0]
    pix = (batch[0, 0] / 2 + 0.5) * 255
    assert pix[0, 0] == pytest.approx(200, abs=1) and pix[40, 40] == pytest.approx(0, abs=1)
    new = ModelInfo.from_props({**props, "ferhal.crop_margin": "0.5"})
    batch, _ = prepare(from_array(img), [(0, 0, 20, 20)], new)
    assert (batch[0, 0] / 2 + 0.5).max() * 255 == pytest.approx(0, abs=1)  # clamped: nothing from outside


def test_bad_margin_is_a_model_error(rec):
    from ferhal import ModelError

    props = rec.model.info.to_props()
    for bad in ("-0.1", "wide", "nan", "3"):
        with pytest.raises(ModelError, match="ferhal.crop_margin"):
            ModelInfo.from_props({**props, "ferhal.crop_margin": bad})


def _turned(img: np.ndarray, angle: float) -> np.ndarray:
    h, w = img.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), angle, 1.0)
    return cv2.warpAffine(img, m, (w, h), borderMode=cv2.BORDER_REPLICATE)


def test_a_tilted_face_is_turned_upright_before_the_model(rec, faces_dir):
    """Grace Hopper turned 20 degrees: with the landmarks the crop has level eyes and she stays Neutral."""
    turned = _turned(_photo(faces_dir, "grace_hopper.jpg"), 20)
    det = rec.detector.detect(turned)[0]
    from ferhal.fer.crop import aligned, eye_angle

    assert eye_angle(det.landmarks) == pytest.approx(-20, abs=6)
    crop = aligned(cv2.cvtColor(turned, cv2.COLOR_BGR2GRAY), det.box, rec.model.info, eye_angle(det.landmarks))
    again = rec.detector.detect(cv2.cvtColor(cv2.resize(crop, (256, 256)), cv2.COLOR_GRAY2BGR))
    assert len(again) == 1 and abs(eye_angle(again[0].landmarks)) < 6
    assert rec.align
    faces = rec(turned)
    plain = Recognizer(rec.model, rec.detector, align=False)(turned)
    assert faces[0].category == Expression.NEUTRAL
    assert faces[0].scores[Expression.NEUTRAL] > plain[0].scores[Expression.NEUTRAL] + 0.2


def test_an_upright_face_gets_the_plain_crop(rec, faces_dir):
    img = _photo(faces_dir, "astronaut.png")
    a = rec(img)[0]
    b = Recognizer(rec.model, rec.detector, align=False)(img)[0]
    assert a.scores == b.scores  # eyes within 3 degrees of level: no turning, the same crop


SLIVERS = [(1, 1, 3), (2, 2), (16, 16, 3), (1, 2000, 3), (2000, 1), (33, 3000, 3), (19, 640, 3)]


@pytest.mark.parametrize("kind", ["yunet", "haar", "none"])
@pytest.mark.parametrize("shape", SLIVERS)
def test_slivers_and_tiny_images_give_no_face_not_a_crash(rec, kind, shape):
    """YuNet returned infinite boxes for a 16x16 or 1x2000 image (OverflowError); they hold no face."""
    r = Recognizer(rec.model, FaceDetector(DetectorConfig(kind=kind)))
    faces = r(np.zeros(shape, np.uint8))
    assert faces == [] if kind != "none" else [f.box for f in faces] == [(0, 0, shape[1], shape[0])]


def test_esr9_descriptor_crops_the_box_as_it_is_in_fractions():
    from ferhal.fer.descriptor import load_descriptor

    info = load_descriptor("esr9", scores="logits", affect="affect")
    assert info.crop_margin == 0.0 and not info.crop_square
    assert info.to_props()["ferhal.crop_margin"] == "0" and "ferhal.crop_pad" not in info.to_props()
    assert margin_region((10, 20, 30, 40), info, 100, 100) == (10, 20, 40, 60)
