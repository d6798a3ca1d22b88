"""ferhal-cam's sources and frame encoding, and the ferhal-model command line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from ferhal import ConfigError
from ferhal.fer.cam import make_frame, open_source, parse_size
from ferhal.fer.images import from_frame
from ferhal.fer.model_cli import main as model_main
from ferhal.protocol import Encoding, decode, encode


def _img(v: int) -> np.ndarray:
    img = np.zeros((48, 64, 3), np.uint8)
    img[:, :, 0] = v
    return img


def test_folder_source_in_order_and_looping(tmp_path):
    for i, v in enumerate((10, 20, 30)):
        cv2.imwrite(str(tmp_path / f"{i:02d}.png"), _img(v))
    (tmp_path / "notes.txt").write_text("not an image")
    assert [int(im[0, 0, 0]) for im in open_source(str(tmp_path))] == [10, 20, 30]
    looped = open_source(str(tmp_path), loop=True)
    assert [int(next(looped)[0, 0, 0]) for _ in range(7)] == [10, 20, 30, 10, 20, 30, 10]


def test_image_and_video_sources(tmp_path):
    cv2.imwrite(str(tmp_path / "one.jpg"), _img(200))
    assert len(list(open_source(str(tmp_path / "one.jpg")))) == 1
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for v in range(5):
        writer.write(_img(40 * v))
    writer.release()
    frames = list(open_source(str(video)))
    assert len(frames) == 5 and frames[0].shape == (48, 64, 3)
    looped = open_source(str(video), loop=True)
    assert len([next(looped) for _ in range(12)]) == 12


def test_bad_sources_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such image file"):
        open_source(str(tmp_path / "missing.png"))
    with pytest.raises(ConfigError, match="folder holds no images"):
        open_source(str(tmp_path))
    with pytest.raises(ConfigError, match="not a camera index, file, folder or URL"):
        open_source(str(tmp_path / "nothing-here"))
    with pytest.raises(ConfigError, match="WIDTHxHEIGHT"):
        parse_size("big")


@pytest.mark.parametrize("encoding", [Encoding.JPEG, Encoding.PNG, Encoding.BGR8])
def test_make_frame_resizes_and_encodes(encoding):
    img = np.random.default_rng(1).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    msg = make_frame(img, encoding=encoding, source="cam0", seq=4, stamp=123, size=(320, 240), quality=70)
    assert (msg.width, msg.height, msg.encoding, msg.seq, msg.stamp) == (320, 240, encoding, 4, 123)
    back = decode(encode(msg))
    pixels = from_frame(back).pixels
    assert pixels.shape == (240, 320, 3)
    want = cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA)
    if encoding == Encoding.JPEG:
        assert np.abs(pixels.astype(int) - want).mean() < 40  # lossy, but the same picture
    else:
        np.testing.assert_array_equal(pixels, want)


def test_model_info_default(capsys):
    assert model_main(["info", "default"]) == 0
    out = capsys.readouterr().out
    assert "mini-xception" in out
    assert "never outputs   contempt (no class of this model maps to it: it can never output it)" in out
    assert "59534287fdfb125e30a94400296c25ea9f5d706fca93dd8adbbbed916799ea0e" in out


def test_model_info_bad_file_exits_2(tmp_path, capsys):
    (tmp_path / "x.onnx").write_bytes(b"nope")
    assert model_main(["info", str(tmp_path / "x.onnx")]) == 2
    assert "onnxruntime cannot load it" in capsys.readouterr().err


def test_convert_keras_command_shows_progress(fer_hdf5, tmp_path):
    out = tmp_path / "m.onnx"
    proc = subprocess.run(
        [sys.executable, "-m", "ferhal.fer.model_cli", "convert-keras", str(fer_hdf5), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "46/46" in proc.stderr  # the tqdm bar, on stderr
    assert out.stat().st_size > 100_000
    info = subprocess.run(
        [sys.executable, "-m", "ferhal.fer.model_cli", "info", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "angry->anger" in info.stdout


@pytest.mark.parametrize("fps", [0.0, -1.0, float("nan"), float("inf")])
def test_pacer_refuses_rates_that_are_not_positive_and_finite(fps):
    # nan used to stop the camera after one frame; inf made a loop that never sleeps
    from ferhal.fer.cam import Pacer

    with pytest.raises(ConfigError, match=r"--fps"):
        Pacer(fps)


FACE = str(Path(__file__).resolve().parents[2] / "ferhal" / "data" / "faces" / "astronaut.png")


@pytest.mark.parametrize(
    ("argv", "rule"),
    [
        (["ferhal.fer.cam", FACE, "--topic", "ferhal/frames/#"], "wildcard"),
        (["ferhal.fer.cam", FACE, "--camera", "Cam0", "--node", "cam0"], "key 3 (source)"),
        (["ferhal.fer.node", "--output", "ferhal/expressions/+"], "wildcard"),
        (["ferhal.fer.node", "--input", "ferhal/#/x"], "'#' must be a whole level"),
        (["ferhal.fer.node", "--source", "ESR9"], "key 3 (source)"),
        (["ferhal.fer.node", "--status-interval", "nan"], "--status-interval nan"),
        (["ferhal.fer.node", "--status-interval", "-1"], "--status-interval -1"),
        (["ferhal.fer.node", "--model", "/nonexistent/fer.onnx"], "no such file"),
        (["ferhal.fer.node", "--threads", "0"], "--threads 0: must be >= 1"),
        (["ferhal.fer.node", "--detect-width", "-1"], "detect_width=-1"),
    ],
)
def test_bad_topics_and_sources_refuse_to_start(argv, rule):
    # they used to start, then die at the first frame (or face) with "stopping: ..."; a configuration error
    # is exit 2 (DECISIONS), which `ferhal run` reports once instead of restarting the node for ever
    import socket

    with socket.socket() as s:  # a port where no broker listens (held bound, never listening): checks come first
        s.bind(("127.0.0.1", 0))
        url = f"mqtt://127.0.0.1:{s.getsockname()[1]}"
        proc = subprocess.run([sys.executable, "-m", *argv, "--broker", url], capture_output=True, text=True,
                              timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "cannot start" in proc.stderr and rule in proc.stderr, proc.stderr
    assert "cannot load it" not in proc.stderr  # a bad option is not a broken model file
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


@pytest.mark.parametrize("module", ["ferhal.fer.cam", "ferhal.fer.node"])
def test_unreachable_broker_at_start_is_a_runtime_failure(module):
    """No broker is exit 1 (the supervisor retries it), unlike the configuration errors above."""
    import socket

    with socket.socket() as s:  # held bound (never listening) while the tool runs: no one else can listen there
        s.bind(("127.0.0.1", 0))
        url = f"mqtt://127.0.0.1:{s.getsockname()[1]}"
        argv = [FACE] if module.endswith("cam") else []
        proc = subprocess.run([sys.executable, "-m", module, *argv, "--broker", url], capture_output=True,
                              text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    assert "cannot start" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr

