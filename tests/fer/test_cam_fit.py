"""ferhal-cam keeps the aspect ratio (letterbox by default; crop and stretch on request), holds each image of
a folder for --hold seconds, has a topology camera's defaults and prints one start line (issue 11 §4)."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from ferhal.fer.cam import build_parser, fit_image, open_source


def _portrait() -> np.ndarray:
    """200 wide, 400 tall, white, with a green band over the top 40 rows."""
    img = np.full((400, 200, 3), 255, np.uint8)
    img[:40] = (0, 255, 0)
    return img


def test_letterbox_keeps_the_aspect_ratio_with_black_bars() -> None:
    out = fit_image(_portrait(), (320, 240))  # the default
    assert out.shape == (240, 320, 3)
    # scale min(320/200, 240/400) = 0.6: a 120x240 picture at x = 100..219, black on both sides
    assert (out[:, :100] == 0).all() and (out[:, 220:] == 0).all()
    assert (out[40:, 100:220] == 255).all()
    assert (out[:20, 100:220] == (0, 255, 0)).all()  # the band: 40 rows * 0.6 = 24 rows


def test_crop_fills_and_cuts_stretch_distorts() -> None:
    crop = fit_image(_portrait(), (320, 240), "crop")
    assert crop.shape == (240, 320, 3)
    assert (crop == 255).all()  # scaled by 1.6 to 320x640, rows 200..439 kept: the band is cut off
    stretch = fit_image(_portrait(), (320, 240), "stretch")
    assert stretch.shape == (240, 320, 3)
    assert (stretch[:20] == (0, 255, 0)).all() and (stretch[30:] == 255).all()  # 40 * 240/400 = 24 rows
    same = np.zeros((240, 320, 3), np.uint8)
    assert fit_image(same, (320, 240)) is same


def test_defaults_are_a_topology_cameras() -> None:
    a = build_parser().parse_args([])
    # ferhal/topology/schema.toml [camera]: fps 30.0, no size (native), format jpeg, quality 85, loop true
    assert (a.fps, a.size, a.encoding, a.quality, a.loop, a.fit, a.hold) == (
        30.0, "native", "jpeg", 85, True, "letterbox", 0.0)
    assert build_parser().parse_args(["--no-loop"]).loop is False


def test_hold_repeats_each_image(tmp_path: Path) -> None:
    for name, value in (("a.png", 10), ("b.png", 20)):
        cv2.imwrite(str(tmp_path / name), np.full((8, 8, 3), value, np.uint8))
    frames = open_source(str(tmp_path), loop=True, repeat=3)
    got = [int(next(frames)[0, 0, 0]) for _ in range(8)]
    assert got == [10, 10, 10, 20, 20, 20, 10, 10]


def test_cli_letterboxes_holds_and_prints_one_start_line(tmp_path: Path, broker, closing) -> None:
    import ferhal
    from ferhal.fer.images import from_frame
    from ferhal.protocol import FrameMessage

    folder = tmp_path / "faces"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.png"), _portrait())
    cv2.imwrite(str(folder / "b.png"), np.full((400, 200, 3), 128, np.uint8))
    got: list[FrameMessage] = []
    done = threading.Event()

    def on_frame(topic: str, msg: object) -> None:
        if isinstance(msg, FrameMessage):
            got.append(msg)
            if len(got) >= 4:
                done.set()

    bus = closing(ferhal.connect(broker.url))
    bus.subscribe("ferhal/frames/cam0", on_frame)
    r = subprocess.run([sys.executable, "-m", "ferhal.fer.cam", str(folder), "--size", "320x240", "--fps", "20",
                        "--hold", "0.1", "--count", "4", "--encoding", "png", "--broker", broker.url],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert done.wait(10), len(got)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 2, r.stderr  # the start line, and the count at the end
    assert f"{folder} -> ferhal/frames/cam0 at 20 fps, 320x240 (letterbox), png, each image held 0.1 s" in lines[0]
    pixels = [from_frame(m).pixels for m in got]
    assert all(p.shape == (240, 320, 3) for p in pixels)
    assert (pixels[0][:, :100] == 0).all() and (pixels[0][100, 150] == 255).all()  # letterboxed
    assert [int(p[200, 160, 0]) for p in pixels] == [255, 255, 128, 128]  # each image held 2 frames


@pytest.mark.parametrize("bad", [["--hold", "-1"], ["--fit", "squash"]])
def test_bad_fit_and_hold(bad: list[str]) -> None:
    r = subprocess.run([sys.executable, "-m", "ferhal.fer.cam", "0", *bad, "--broker", "mqtt://127.0.0.1:1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and (bad[0] in r.stderr), r.stderr
