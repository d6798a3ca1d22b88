"""Image bombs (issue 18 item 1): frames whose bytes lie about their format or size are refused before
OpenCV decodes them, and a process fed them stays inside the memory bound the README states."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import zlib

import cv2
import numpy as np
import pytest

from ferhal.fer.images import DEFAULT_MAX_PIXELS, ImageError, from_frame, header_size, sniff
from ferhal.protocol import Encoding, FrameMessage

#: README "Memory bounds": ferhal-fer with the default pixel budget (8 MP) stays under this peak RSS,
#: and one frame (the largest the budget admits, or any refused one) adds at most FRAME_GROWTH_MIB
FER_BOUND_MIB = 256
FRAME_GROWTH_MIB = 64


def _frame(data: bytes, w: int = 320, h: int = 240, enc: Encoding = Encoding.JPEG) -> FrameMessage:
    return FrameMessage(source="cam", seq=1, stamp=1, width=w, height=h, encoding=enc, data=data)


def _jpeg(w: int, h: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full((h, w, 3), 128, np.uint8))
    assert ok
    return buf.tobytes()


def app_padded_jpeg(w: int, h: int, padding: int = 128 * 1024) -> bytes:
    """A real w×h JPEG with ``padding`` bytes of APP1 segments between SOI and the frame header."""
    body = _jpeg(w, h)
    seg = b"\xff\xe1" + struct.pack(">H", 65535) + b"\0" * 65533
    n = -(-padding // len(seg))
    return body[:2] + seg * n + body[2:]


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def honest_big_png(side: int = 16384) -> bytes:
    """A valid side×side greyscale PNG of zeros (a few KB compressed, side² bytes decoded)."""
    raw = zlib.compress((b"\0" + b"\0" * side) * side, 9)
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", raw) + _png_chunk(b"IEND", b"")


def tiff_bytes(w: int, h: int) -> bytes:
    ok, buf = cv2.imencode(".tiff", np.zeros((h, w), np.uint8))
    assert ok
    return buf.tobytes()


def webp_bytes(w: int, h: int) -> bytes:
    ok, buf = cv2.imencode(".webp", np.zeros((h, w, 3), np.uint8))
    assert ok
    return buf.tobytes()


# --------------------------------------------------------------------------- unit: sniffing, headers


def test_sniff_names_the_container_from_its_magic_bytes():
    assert sniff(_jpeg(8, 8)) == "jpeg"
    assert sniff(b"\x89PNG\r\n\x1a\n" + b"\0" * 16) == "png"
    assert sniff(b"II*\x00" + b"\0" * 8) == "tiff"
    assert sniff(b"MM\x00*" + b"\0" * 8) == "tiff"
    assert sniff(b"RIFF\x10\x00\x00\x00WEBPVP8 ") == "webp"
    assert sniff(b"BM" + b"\0" * 20) == "bmp"
    assert sniff(b"GIF89a" + b"\0" * 8) == "gif"
    assert sniff(b"hello world") is None


def test_a_jpeg_frame_that_is_really_a_tiff_or_webp_is_refused_before_decoding():
    for data, kind in ((tiff_bytes(320, 240), "tiff"), (webp_bytes(320, 240), "webp")):
        with pytest.raises(ImageError, match=f"{kind}.*labelled jpeg|labelled jpeg.*{kind}"):
            from_frame(_frame(data))


def test_the_jpeg_frame_header_is_found_after_128_kb_of_app_segments():
    data = app_padded_jpeg(320, 240)
    assert len(data) > 128 * 1024
    assert header_size(data, Encoding.JPEG) == (320, 240)
    assert from_frame(_frame(data)).width == 320  # an honest padded JPEG still decodes


def test_an_app_padded_jpeg_that_lies_about_its_size_is_refused():
    data = app_padded_jpeg(8000, 8000)
    with pytest.raises(ImageError, match="8000x8000"):
        from_frame(_frame(data, 320, 240))


def test_a_jpeg_without_a_frame_header_is_refused():
    body = _jpeg(320, 240)
    sof = body.index(b"\xff\xc0")
    truncated = body[:sof]  # everything before the frame header
    with pytest.raises(ImageError, match="no .*header"):
        from_frame(_frame(truncated))
    endless = body[:2] + (b"\xff\xe1\x00\x04ab" * 5000)  # APP segments only, never a frame header
    with pytest.raises(ImageError, match="no .*header"):
        from_frame(_frame(endless))


def test_the_pixel_budget_is_checked_before_decoding():
    assert DEFAULT_MAX_PIXELS == 8_000_000
    png = honest_big_png()
    with pytest.raises(ImageError, match="pixel budget"):
        from_frame(_frame(png, 16384, 16384, Encoding.PNG))
    ok = _jpeg(640, 480)
    assert from_frame(_frame(ok, 640, 480), max_pixels=640 * 480).width == 640
    with pytest.raises(ImageError, match="pixel budget of 307199"):
        from_frame(_frame(ok, 640, 480), max_pixels=640 * 480 - 1)
    raw = np.zeros((3000, 3000, 3), np.uint8).tobytes()  # raw encodings are budgeted too
    with pytest.raises(ImageError, match="pixel budget"):
        from_frame(_frame(raw, 3000, 3000, Encoding.BGR8))


def test_a_truncated_huge_jpeg_is_refused_by_the_budget():
    hdr = _jpeg(8, 8)
    sof = hdr.index(b"\xff\xc0")
    data = bytearray(hdr[: sof + 9])
    data[sof + 5 : sof + 9] = struct.pack(">HH", 16384, 16384)
    with pytest.raises(ImageError, match="pixel budget"):
        from_frame(_frame(bytes(data), 16384, 16384))


# --------------------------------------------------------------------------- options


def test_ferhal_fer_and_ferhal_cam_take_max_pixels():
    from ferhal.fer import cam, node

    assert node.build_parser().parse_args([]).max_pixels == DEFAULT_MAX_PIXELS
    assert node.build_parser().parse_args(["--max-pixels", "1000"]).max_pixels == 1000
    assert cam.build_parser().parse_args([]).max_pixels == DEFAULT_MAX_PIXELS
    assert cam.build_parser().parse_args(["--max-pixels", "1000"]).max_pixels == 1000


def test_topology_components_take_max_pixels_and_pass_it_on():
    from ferhal.topology.model import parse_topology
    from ferhal.topology.runner import child_args

    topo = parse_topology(
        """
        [nodes.a]
        [[nodes.a.camera]]
        name = "cam0"
        source = "0"
        max_pixels = 1000
        [[nodes.a.fer]]
        max_pixels = 2000
        [[nodes.a.forward]]
        from = "ferhal/frames/cam0"
        to = "ferhal/frames/esr9"
        resize = [320, 240]
        max_pixels = 3000
        """
    )
    node = topo.node("a")
    cam, fer, fwd = node.of_kind("camera")[0], node.of_kind("fer")[0], node.of_kind("forward")[0]
    assert fwd["max_pixels"] == 3000
    cam_args, fer_args = child_args(cam, topo.broker, "a", False), child_args(fer, topo.broker, "a", False)
    assert "--max-pixels=1000" in cam_args and "--max-pixels=2000" in fer_args
    default = parse_topology('[nodes.a]\n[[nodes.a.fer]]\n').node("a").of_kind("fer")[0]
    assert default["max_pixels"] == DEFAULT_MAX_PIXELS


def test_a_forward_refuses_a_frame_over_its_budget():
    from ferhal.topology.forward import transform_frame

    frame = _frame(_jpeg(640, 480), 640, 480)
    assert transform_frame(frame, (320, 240), None, max_pixels=640 * 480).width == 320
    with pytest.raises(ImageError, match="pixel budget"):
        transform_frame(frame, (320, 240), None, max_pixels=1000)


def test_opencv_gets_the_budget_before_it_is_imported():
    code = (
        "import os, sys\n"
        "from ferhal.fer.images import set_opencv_budget\n"
        "assert 'cv2' not in sys.modules\n"
        "print(set_opencv_budget(1234), os.environ['OPENCV_IO_MAX_IMAGE_PIXELS'])\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_IO_MAX_IMAGE_PIXELS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "1234"]


# --------------------------------------------------------------------------- memory of a real FER node

_PEAK = r"""
import json, sys
from ferhal.fer.node import FerNode
from ferhal.fer.recognizer import Recognizer
from ferhal.protocol import FrameMessage, decode
node = FerNode(Recognizer.load("default"))
data, frames, pos = open(sys.argv[1], "rb").read(), [], 0
while pos < len(data):  # 4-byte big-endian length, then an encoded FrameMessage
    n = int.from_bytes(data[pos:pos + 4], "big")
    frames.append(decode(data[pos + 4:pos + 4 + n]))
    pos += 4 + n
del data
def status(key):
    with open("/proc/self/status") as f:
        return int(next(ln for ln in f if ln.startswith(key + ":")).split()[1])
# VmHWM, not ru_maxrss: after fork+exec, ru_maxrss still counts the parent's (pytest's) size
loaded, rss = status("VmHWM"), status("VmRSS")
with open("/proc/self/clear_refs", "w") as f:  # Linux: reset VmHWM, so the frames' own peak is seen
    f.write("5")
for f in frames:
    node.process(f)
print(json.dumps({"peak_kib": max(loaded, status("VmHWM")), "growth_kib": status("VmHWM") - rss,
                  "errors": sum(node.errors.values()), "frames": node.frames}))
"""


@pytest.mark.slow
def test_ferhal_fer_stays_inside_its_memory_bound_when_fed_image_bombs(tmp_path):
    from ferhal.protocol import encode

    bombs = [
        _frame(app_padded_jpeg(8000, 8000), 320, 240),  # SOF after 128 KB of APP segments
        _frame(app_padded_jpeg(8000, 8000), 8000, 8000),  # honest about it: over the budget
        _frame(tiff_bytes(8000, 8000)),  # TIFF labelled jpeg
        _frame(webp_bytes(4000, 4000)),  # WebP labelled jpeg
        _frame(honest_big_png(), 16384, 16384, Encoding.PNG),  # honest 16384² PNG
    ]
    rng = np.random.default_rng(1)  # noise: the largest JPEG an 8 MP camera could send
    ok, honest = cv2.imencode(".jpg", rng.integers(0, 255, (2448, 3264, 3), dtype=np.uint8))
    assert ok and 2448 * 3264 <= DEFAULT_MAX_PIXELS
    wire = [encode(f) for f in [*bombs, _frame(honest.tobytes(), 3264, 2448)]]
    (tmp_path / "frames.bin").write_bytes(b"".join(len(w).to_bytes(4, "big") + w for w in wire))
    out = subprocess.run([sys.executable, "-c", _PEAK, str(tmp_path / "frames.bin")], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["frames"] == len(bombs) + 1 and result["errors"] == len(bombs)
    assert result["growth_kib"] / 1024 < FRAME_GROWTH_MIB, result
    assert result["peak_kib"] / 1024 < FER_BOUND_MIB, result


def test_ferhal_cam_images_over_the_budget_are_refused_by_opencv(tmp_path):
    path = tmp_path / "big.png"
    assert cv2.imwrite(str(path), np.zeros((200, 200, 3), np.uint8))
    code = (
        "import sys\n"
        "from ferhal.fer.images import set_opencv_budget\n"
        "set_opencv_budget(int(sys.argv[2]))\n"
        "from ferhal.fer.cam import open_source\n"
        "print(len(list(open_source(sys.argv[1]))))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "OPENCV_IO_MAX_IMAGE_PIXELS"}
    for budget, shown in ((200 * 200 - 1, "0"), (200 * 200, "1")):
        out = subprocess.run([sys.executable, "-c", code, str(path), str(budget)], capture_output=True, text=True,
                             env=env, timeout=60)
        assert out.returncode == 0, out.stderr
        assert out.stdout.split()[-1] == shown, (budget, out.stdout, out.stderr[-500:])
