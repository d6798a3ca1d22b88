"""``ferhal-model eval`` on a small labelled folder built here from the bundled photographs."""

from __future__ import annotations

import io
import json

import cv2
import numpy as np
import pytest

from ferhal.fer.evaluate import place_in_frame
from ferhal.fer.model_cli import main as model_main
from ferhal.fer.progress import Progress


@pytest.fixture(scope="module")
def photos(faces_dir):
    return cv2.imread(str(faces_dir / "astronaut.png")), cv2.imread(str(faces_dir / "grace_hopper.jpg"))


@pytest.fixture
def labelled(tmp_path, photos):
    """happy/ 3 astronauts, Neutral/ 3 Grace Hoppers, contempt/ 1 Grace Hopper, sadness/ one faceless picture,
    a corrupt JPEG and a text file."""
    a, g = photos
    root = tmp_path / "set"
    half = cv2.INTER_AREA
    sets = {
        "happy": [a, a[:, ::-1], cv2.resize(a, (256, 256), interpolation=half)],
        "Neutral": [g, g[:, ::-1], cv2.resize(g, (256, 300), interpolation=half)],
        "contempt": [g[60:420, 120:420]],
        "sadness": [cv2.GaussianBlur(np.random.default_rng(3).integers(0, 256, (200, 200, 3), np.uint8), (9, 9), 0)],
    }
    for folder, imgs in sets.items():
        (root / folder).mkdir(parents=True)
        for k, img in enumerate(imgs):
            cv2.imwrite(str(root / folder / f"{k}.png"), np.ascontiguousarray(img))
    (root / "sadness" / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    (root / "sadness" / "notes.txt").write_text("not an image")
    return root


def test_eval_figures_json_and_png(labelled, tmp_path, capsys):
    out = tmp_path / "out"
    assert model_main(["eval", str(labelled), "--frame", "640x480", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "can never output contempt" in text
    s = json.loads((out / "confusion.json").read_text())
    assert s["images"] == 8 and s["unreadable"] == [str(labelled / "sadness" / "broken.jpg")]
    assert s["accuracy"] == 6 / 8 and s["detection_rate"] == 7 / 8 and s["accuracy_on_detected"] == 6 / 7
    assert s["recall"] == {"happy": 1.0, "sad": 0.0, "contempt": 0.0, "neutral": 1.0} or s["recall"] == {
        "neutral": 1.0, "happy": 1.0, "sad": 0.0, "contempt": 0.0}
    assert s["mean_recall"] == 0.5 and s["mean_recall_outputtable"] == pytest.approx(2 / 3)
    assert s["never_outputs"] == ["contempt"]
    assert s["columns"] == ["neutral", "happy", "sad", "surprise", "fear", "disgust", "anger", "contempt", "no face"]
    m = s["matrix"]
    assert m[0] == [3, 0, 0, 0, 0, 0, 0, 0, 0] and m[1] == [0, 3, 0, 0, 0, 0, 0, 0, 0]
    assert m[2] == [0, 0, 0, 0, 0, 0, 0, 0, 1] and m[7] == [1, 0, 0, 0, 0, 0, 0, 0, 0]
    png = cv2.imread(str(out / "confusion.png"))
    assert png is not None and png.shape[1] > 9 * 50 and png.shape[0] > 4 * 50  # 9 columns, 4 rows present
    assert "accuracy            0.750" in text and "recall contempt    0.000  (the model can never output it)" in text


def test_eval_pre_cropped_faces_with_detector_none(tmp_path, photos, capsys):
    a, g = photos
    root = tmp_path / "faces"
    (root / "joy").mkdir(parents=True)
    (root / "neutral").mkdir()
    cv2.imwrite(str(root / "joy" / "a.png"), a[50:190, 160:285])
    cv2.imwrite(str(root / "neutral" / "g.png"), g[100:350, 170:370])
    assert model_main(["-q", "eval", str(root), "--detector", "none", "-o", str(tmp_path / "o")]) == 0
    s = json.loads((tmp_path / "o" / "confusion.json").read_text())
    assert s["accuracy"] == 1.0 and s["detection_rate"] == 1.0 and s["detector"] == "none"


def test_unknown_folder_name_lists_the_known_ones(tmp_path, capsys):
    (tmp_path / "set" / "bored").mkdir(parents=True)
    assert model_main(["eval", str(tmp_path / "set"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "folder name 'bored' is not a known class; known names: afraid, anger, angry" in err
    assert "sadness" in err and "--labels" in err and not (tmp_path / "o").exists()


def test_a_labels_file_adds_names(tmp_path, photos, capsys):
    (tmp_path / "set" / "bored").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "set" / "bored" / "g.png"), photos[1])
    labels = tmp_path / "mine.toml"
    labels.write_text('[labels]\nbored = "neutral"\n')
    assert model_main(["-q", "eval", str(tmp_path / "set"), "--labels", str(labels), "-o", str(tmp_path / "o")]) == 0
    assert json.loads((tmp_path / "o" / "confusion.json").read_text())["recall"] == {"neutral": 1.0}
    labels.write_text('[labels]\nbored = "meh"\n')
    assert model_main(["eval", str(tmp_path / "set"), "--labels", str(labels)]) == 2
    assert "labels.bored = 'meh': must be one of neutral, happy, sad" in capsys.readouterr().err


def test_bad_frame_size_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        model_main(["eval", str(tmp_path), "--frame", "big"])
    assert exc.value.code == 2 and "expected WIDTHxHEIGHT" in capsys.readouterr().err


def test_place_in_frame_keeps_size_and_shrinks_large_images():
    small = np.full((48, 48, 3), 200, np.uint8)
    f = place_in_frame(small, (320, 240))
    assert f.shape == (240, 320, 3) and f[96:144, 136:184].min() == 200 and f[0, 0, 0] == 96
    big = place_in_frame(np.full((600, 400, 3), 200, np.uint8), (320, 240))
    # shrunk to 160x240, centred
    assert big[:, 80:240].min() == 200 and big[:, :80].max() == 96 and big[:, 240:].max() == 96


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_draws_on_a_tty_and_is_silent_in_a_pipe():
    tty, pipe = _Tty(), io.StringIO()
    for stream in (tty, pipe):
        bar = Progress(4, "eval", stream=stream, interval=0.0)
        for _ in range(4):
            bar.step()
        bar.close()
    assert tty.getvalue().startswith("\reval 1/4 [######..................]  25%")
    assert tty.getvalue().endswith("\reval 4/4 [########################] 100%\n")
    assert pipe.getvalue() == ""
