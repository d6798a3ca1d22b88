"""ferhal.fer.images at its edges: arrays it refuses, ``--max-pixels``, frame encodings of docs/PROTOCOL.md §1
(key 22: 0 jpeg, 1 png, 2 bgr8, 3 rgb8, 4 mono8), and the JPEG/PNG header walk on hand-built headers."""

from __future__ import annotations

import argparse
import os
import struct
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from ferhal.fer import images
from ferhal.fer.images import ImageError, from_array, header_size, max_pixels_arg, sniff, to_image


@pytest.mark.parametrize(("array", "message"), [
    ([[1, 2]], "image: got list, expected a numpy array or a FrameMessage"),
    (np.zeros((0, 4), np.uint8), "image: shape (0, 4) is empty"),
    (np.zeros((2, 2), np.float32), "image: dtype float32, expected uint8"),
    (np.zeros((2, 2, 4), np.uint8), "image: shape (2, 2, 4), expected (H, W, 3) BGR or (H, W) grey"),
    (np.zeros((2, 2, 2, 3), np.uint8), "image: shape (2, 2, 2, 3), expected (H, W, 3) BGR or (H, W) grey"),
])
def test_arrays_that_are_no_image_are_refused(array: object, message: str) -> None:
    with pytest.raises(ImageError) as exc:
        from_array(array)
    assert str(exc.value) == message


def test_a_one_channel_array_is_grey_and_keeps_its_size() -> None:
    img = from_array(np.full((3, 5, 1), 7, np.uint8))
    assert img.order == "grey" and (img.width, img.height) == (5, 3)
    assert img.grey().shape == (3, 5) and int(img.grey()[0, 0]) == 7


def test_to_image_refuses_what_is_neither_array_nor_frame() -> None:
    with pytest.raises(ImageError, match="image: got str, expected a numpy array or a FrameMessage"):
        to_image("a picture")


@pytest.mark.parametrize("text", ["0", "-5", "lots", "1.5"])
def test_max_pixels_must_be_a_whole_number_of_at_least_one(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError) as exc:
        max_pixels_arg(text)
    assert str(exc.value) == f"{text!r}: must be a whole number of pixels >= 1 (width x height)"
    assert max_pixels_arg("307200") == 307200


def test_opencv_budget_cannot_change_once_cv2_is_loaded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OPENCV_IO_MAX_IMAGE_PIXELS", raising=False)
    assert images.set_opencv_budget(1000) is False  # cv2 is imported by this test module
    assert "OPENCV_IO_MAX_IMAGE_PIXELS" not in os.environ


def _frame(enc: int, w: int, h: int, data: bytes) -> SimpleNamespace:
    return SimpleNamespace(encoding=enc, width=w, height=h, data=data)


def test_an_unknown_encoding_is_named_with_the_known_ones() -> None:
    with pytest.raises(ImageError) as exc:
        to_image(_frame(9, 2, 2, b"\0" * 4))
    assert str(exc.value) == "frame encoding: 9 is not one of 0 jpeg, 1 png, 2 bgr8, 3 rgb8, 4 mono8"


def test_raw_encodings_are_viewed_in_their_channel_order() -> None:
    rgb = to_image(_frame(3, 2, 1, bytes([255, 0, 0, 0, 0, 255])))
    assert rgb.order == "rgb" and rgb.pixels.shape == (1, 2, 3)
    assert rgb.grey().tolist() == [[76, 29]]  # red and blue by luma (0.299, 0.114)
    mono = to_image(_frame(4, 3, 1, bytes([1, 2, 3])))
    assert mono.order == "grey" and mono.pixels.tolist() == [[1, 2, 3]]


def test_a_png_labelled_frame_whose_ihdr_is_missing_is_refused() -> None:
    data = b"\x89PNG\r\n\x1a\n" + b"\0\0\0\rXXXX" + b"\0" * 20  # the first chunk is not IHDR
    with pytest.raises(ImageError) as exc:
        to_image(_frame(1, 2, 2, data))
    assert str(exc.value) == "frame data: no png frame header with the image size found; refused, not decoded"


@pytest.mark.parametrize(("head", "name"), [(b"P5\n2 2\n255\n", "pnm"), (b"P7\nWIDTH 1\n", "pnm"),
                                            (b"RIFF\0\0\0\0WEBPVP8 ", "webp"), (b"P8", None), (b"", None)])
def test_sniff_names_containers_opencv_would_decode(head: bytes, name: str | None) -> None:
    assert sniff(head) == name


def _seg(marker: int, body: bytes) -> bytes:
    return bytes([0xFF, marker]) + struct.pack(">H", len(body) + 2) + body


SOF0 = _seg(0xC0, bytes([8]) + struct.pack(">HH", 48, 64) + b"\x01\x01\x11\x00")  # height 48, width 64


def test_jpeg_header_walk_skips_fill_bytes_and_standalone_markers() -> None:
    data = b"\xff\xd8" + _seg(0xE0, b"JFIF\0" + b"\0" * 9) + b"\xff\xff\xff" + b"\xff\xd0" + b"\xff\x01" + SOF0
    assert header_size(data, images.JPEG) == (64, 48)


@pytest.mark.parametrize("data", [
    b"\x89PNG",  # not a JPEG at all
    b"\xff\xd8" + _seg(0xDA, b"\0" * 4) + SOF0,  # a scan before any frame header
    b"\xff\xd8" + b"\xff\xe0\x00\x01" + SOF0,  # a segment length below 2
    b"\xff\xd8" + SOF0[:8],  # the frame header is cut short
    b"\xff\xd8" + b"\x00\x00\x00\x00",  # no marker where one must be
])
def test_jpeg_header_walk_finds_no_size_in_broken_headers(data: bytes) -> None:
    assert header_size(data, images.JPEG) is None


def test_jpeg_header_walk_is_bounded_in_segments() -> None:
    many = b"\xff\xd8" + _seg(0xE1, b"") * (images._MAX_JPEG_SEGMENTS + 1) + SOF0
    assert header_size(many, images.JPEG) is None
    few = b"\xff\xd8" + _seg(0xE1, b"") * 10 + SOF0  # positive control: a reachable header is found
    assert header_size(few, images.JPEG) == (64, 48)


def test_a_real_jpeg_from_opencv_reports_its_size() -> None:
    ok, buf = cv2.imencode(".jpg", np.zeros((30, 40, 3), np.uint8))
    assert ok and header_size(buf.tobytes(), images.JPEG) == (40, 30)
    assert to_image(_frame(0, 40, 30, buf.tobytes())).pixels.shape == (30, 40, 3)
