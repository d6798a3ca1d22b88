"""``ferhal encode`` / ``ferhal decode`` given wrong inputs: bad number lists, bad images, too much hex; exit 2."""

from __future__ import annotations

import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from ferhal import codec_cli
from ferhal.codec_cli import decode_main, encode_main


def _usage_error(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as info:
        encode_main(argv)
    assert info.value.code == 2
    return capsys.readouterr().err.strip().splitlines()[-1]


@pytest.mark.parametrize(("argv", "message"), [
    (["--scores", "0.5,0.5"], "argument --scores: expected 8 comma-separated numbers, got 2"),
    (["--votes", "1,2,3,4,5,6,7,x"], "argument --votes: invalid literal for int() with base 10: 'x'"),
    (["--face", "1 2 3"], "argument --face: expected 4 comma-separated integers, got 3"),
    (["--scores", "a,b,c,d,e,f,g,h"], "argument --scores: could not convert string to float: 'a'"),
])
def test_bad_number_lists_are_usage_errors_naming_the_option(capsys, argv: list[str], message: str) -> None:
    line = _usage_error(capsys, ["expression", "--category", "happy", *argv])
    assert line == f"ferhal encode expression: {message} (see ferhal encode expression --help)"


def test_number_lists_accept_commas_and_spaces(capsys) -> None:
    assert encode_main(["expression", "--category", "happy", "--stamp", "1", "--face", "1, 2,3 4",
                        "--votes", "0 0 0 0 0 0 0 9", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["message"]["face"] == [1, 2, 3, 4] and out["message"]["votes"] == [0, 0, 0, 0, 0, 0, 0, 9]


def _jpeg(tmp_path: Path, w: int, h: int) -> Path:
    ok, buf = cv2.imencode(".jpg", np.zeros((h, w, 3), np.uint8))
    assert ok
    path = tmp_path / "face.jpg"
    path.write_bytes(buf.tobytes())
    return path


def test_a_jpeg_is_recognised_by_its_magic_and_checked_against_its_size(tmp_path: Path, capsys) -> None:
    path = _jpeg(tmp_path, 6, 4)
    assert encode_main(["frame", str(path), "--width", "6", "--height", "4", "--stamp", "1", "--json"]) == 0
    msg = json.loads(capsys.readouterr().out)["message"]
    assert msg["encoding"] == "jpeg" and (msg["width"], msg["height"]) == (6, 4)
    assert encode_main(["frame", str(path), "--width", "4", "--height", "6"]) == 2
    assert capsys.readouterr().err == (f"ferhal encode: {path}: the image is 6x4 but --width/--height say 4x6\n")


def test_a_jpeg_without_a_size_in_its_header(tmp_path: Path, capsys) -> None:
    path = tmp_path / "cut.jpg"
    path.write_bytes(b"\xff\xd8\xff\xe0\x00\x10JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00")
    assert encode_main(["frame", str(path), "--width", "6", "--height", "4"]) == 2
    assert capsys.readouterr().err == (
        f"ferhal encode: {path}: no image size in its jpeg header (corrupt or truncated?)\n")


def test_an_unreadable_image(tmp_path: Path, capsys) -> None:
    missing = tmp_path / "none.png"
    assert encode_main(["frame", str(missing), "--width", "6", "--height", "4"]) == 2
    assert capsys.readouterr().err == f"ferhal encode: cannot read the image: No such file or directory: {missing}\n"
    assert encode_main(["frame", str(tmp_path), "--width", "6", "--height", "4"]) == 2
    assert capsys.readouterr().err == f"ferhal encode: cannot read the image: Is a directory: {tmp_path}\n"


def test_an_image_over_the_limit_is_refused_before_it_is_read_whole(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setattr(codec_cli, "MAX_IMAGE_BYTES", 1 << 20)
    path = tmp_path / "big.raw"
    path.write_bytes(bytes((1 << 20) + 1))
    assert encode_main(["frame", str(path), "--width", "1024", "--height", "1024", "--encoding", "mono8"]) == 2
    assert capsys.readouterr().err == f"ferhal encode: {path}: larger than 1 MiB, too big for one frame\n"
    path.write_bytes(bytes(1 << 20))  # exactly the limit: a 1024 x 1024 mono8 frame
    assert encode_main(["frame", str(path), "--width", "1024", "--height", "1024", "--encoding", "mono8",
                        "--hex"]) == 0


def test_decode_refuses_more_input_than_its_limit(capsys, monkeypatch) -> None:
    monkeypatch.setattr(codec_cli, "MAX_HEX_CHARS", 64)
    monkeypatch.setattr("sys.stdin", io.StringIO("a0" * 33))
    assert decode_main(["-"]) == 2
    assert capsys.readouterr().err == "ferhal decode: more than 64 characters of input; decode smaller pieces\n"
    assert decode_main(["a0" * 33]) == 2  # the same limit for hex on the command line
    assert capsys.readouterr().err.startswith("ferhal decode: more than 64 characters")
