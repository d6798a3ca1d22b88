"""The ``ferhal encode`` / ``ferhal decode`` console commands, run as a user would."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

FERHAL = str(Path(sys.executable).with_name("ferhal"))
SPEC_FRAMED = "02a606010107021b07060a24181e400c0364657372390a010bf93b0366ee00"


def run(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([FERHAL, *args], input=stdin, capture_output=True, text=True, timeout=60)


def test_encode_spec_example() -> None:
    r = run("encode", "expression", "--category", "happy", "--confidence", "0.875", "--source", "esr9",
            "--seq", "7", "--stamp", "1700000000000000", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["framed"] == SPEC_FRAMED and out["bytes"] == 27
    assert out["message"]["category"] == "happy"


def test_decode_framed_from_stdin() -> None:
    r = run("decode", "--framed", "--json", "-", stdin=SPEC_FRAMED + "\n")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["message"]["confidence"] == 0.875


def test_bad_input_is_a_clear_error() -> None:
    r = run("encode", "expression", "--category", "joy")
    assert r.returncode == 2 and "'joy' is not one of" in r.stderr
    r = run("encode", "status", "--state", "online", "--source", "Bad Name")
    assert r.returncode == 2 and "key 3 (source)" in r.stderr
    r = run("decode", "a1")
    assert r.returncode == 1 and "claims 1 pairs" in r.stderr
    r = run("decode", "zz")
    assert r.returncode == 2 and "not hex" in r.stderr
    r = run("decode", "--framed", "0102030400" + SPEC_FRAMED)
    assert r.returncode == 1 and "dropped 1 bad frame" in r.stderr
    r = run("nonsense")
    assert r.returncode == 2 and "unknown command" in r.stderr


#: docs/PROTOCOL.md §2, the 27-byte example expression
SPEC_BARE = "a6 00 01 01 07 02 1b 00 06 0a 24 18 1e 40 00 03 64 65 73 72 39 0a 01 0b f9 3b 00".replace(" ", "")
SPEC_ARGS = ("expression", "--category", "happy", "--confidence", "0.875", "--source", "esr9", "--seq", "7",
             "--stamp", "1700000000000000")


def pipe(first: list[str], second: list[str]) -> tuple[subprocess.CompletedProcess[str], str]:
    """``ferhal FIRST | ferhal SECOND`` with a real pipe between two processes; (second's result, first's stderr)."""
    a = subprocess.Popen([FERHAL, *first], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        b = subprocess.run([FERHAL, *second], stdin=a.stdout, capture_output=True, text=True, timeout=60)
    finally:
        a.stdout.close()
        a_err = a.stderr.read()
        a.stderr.close()
        a.wait(timeout=60)
    assert a.returncode == 0, a_err
    return b, a_err


def test_encode_hex_prints_the_spec_bytes_on_one_line() -> None:
    r = run("encode", *SPEC_ARGS, "--hex")
    assert r.returncode == 0, r.stderr
    assert r.stdout == SPEC_BARE + "\n"
    r = run("encode", *SPEC_ARGS, "--framed")
    assert r.returncode == 0 and r.stdout == SPEC_FRAMED + "\n"


def test_encode_pipes_into_decode() -> None:
    r, _ = pipe(["encode", *SPEC_ARGS, "--hex"], ["decode", "--json", "-"])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["hex"] == SPEC_BARE and out["message"]["source"] == "esr9" and out["message"]["confidence"] == 0.875
    r, _ = pipe(["encode", *SPEC_ARGS, "--framed"], ["decode", "--framed", "--json", "-"])
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["framed"] == SPEC_FRAMED


def test_decode_of_a_framed_stream_without_framed_says_add_framed() -> None:
    r = run("decode", SPEC_FRAMED)
    assert r.returncode == 2
    assert "add --framed" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run("decode", "a1")  # a bad bare message is still its own reason, with no such hint
    assert r.returncode == 1 and "--framed" not in r.stderr


def test_decode_of_text_that_is_not_hex_says_what_it_reads() -> None:
    r = run("decode", "-", stdin="message: {}\n")
    assert r.returncode == 2 and "--hex" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def _png(path: Path, width: int, height: int) -> Path:
    import cv2
    import numpy as np

    ok, data = cv2.imencode(".png", np.zeros((height, width, 3), np.uint8))
    assert ok
    path.write_bytes(data.tobytes())
    return path


def test_encode_frame_checks_the_image_against_width_height_and_encoding(tmp_path: Path) -> None:
    png = _png(tmp_path / "face.png", 8, 4)
    r = run("encode", "frame", str(png), "--width", "8", "--height", "4", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["message"]["encoding"] == "png"
    r = run("encode", "frame", str(png), "--width", "640", "--height", "480")
    assert r.returncode == 2 and "8x4" in r.stderr and "640x480" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = run("encode", "frame", str(png), "--width", "8", "--height", "4", "--encoding", "jpeg")
    assert r.returncode == 2 and "--encoding jpeg" in r.stderr and "png" in r.stderr
    text = tmp_path / "notes.txt"
    text.write_text("not an image\n")
    r = run("encode", "frame", str(text), "--width", "8", "--height", "4")
    assert r.returncode == 2 and "neither a JPEG nor a PNG" in r.stderr
    raw = tmp_path / "pixels.bgr"
    raw.write_bytes(bytes(8 * 4 * 3))
    r = run("encode", "frame", str(raw), "--width", "8", "--height", "4", "--encoding", "bgr8", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["message"]["encoding"] == "bgr8"
    r = run("encode", "frame", str(raw), "--width", "8", "--height", "5", "--encoding", "bgr8")
    assert r.returncode == 2 and "key 23 (data)" in r.stderr


def test_encode_and_decode_usage_errors_are_one_line() -> None:
    r = run("encode", "expression", "--category", "joy")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert r.stderr.startswith("ferhal encode expression: argument --category: 'joy' is not one of")
