"""The mock board on its own: byte parsing, the picture of each face, the ``ferhal-mock icub-face`` CLI."""

from __future__ import annotations

import os
import selectors
import signal
import subprocess
import sys
import termios
import time
import tty
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ferhal import Expression
from ferhal.firmware_mocks import icub_face_draw as draw
from ferhal.firmware_mocks.icub_face import CommandParser, IcubFaceMock


def _host(path: str, baud: int = termios.B9600) -> int:
    """Open the slave as a host program would (raw, at ``baud``) without the driver."""
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    attrs = termios.tcgetattr(fd)
    attrs[4] = attrs[5] = baud
    termios.tcsetattr(fd, termios.TCSANOW, attrs)
    return fd


def test_parser_resynchronises_on_garbage() -> None:
    parser = CommandParser()
    got, dropped = parser.feed(b"\r\nL02xxM0")
    assert got == [("L", 2)] and dropped == b"\r\nxx"
    got, dropped = parser.feed(b"BR0S70M0bL")  # lowercase hex is not a command; a trailing L waits
    assert got == [("M", 0x0B), ("S", 0x70)]
    assert dropped == b"R0M0b"
    got, dropped = parser.feed(b"LFF")  # 'L' + 'LFF': the first L cannot start a command
    assert got == [("L", 0xFF)] and dropped == b"L"
    assert parser.garbage == 10


def test_mock_reads_raw_bytes_from_any_host(mock: IcubFaceMock) -> None:
    fd = _host(mock.path)
    try:
        os.write(fd, b"M3?L01\nR01S4")
        os.write(fd, b"0")
        assert mock.wait_for(lambda m: m.state.eyelids == 0x40)
    finally:
        os.close(fd)
    assert mock.commands == ["L01", "R01", "S40"]
    assert mock.state.codes == {"L": 1, "R": 1, "M": 0, "S": 0x40}
    assert mock.errors["garbage"] == 4  # "M3?" and "\n"


def test_mock_sees_wrong_speed_as_garbled(mock: IcubFaceMock) -> None:
    fd = _host(mock.path, termios.B4800)
    try:
        os.write(fd, b"L08R08M16")
        assert mock.wait_for(lambda m: m.errors["garbled"] == 9)
        assert mock.line_speed() == 4800
    finally:
        os.close(fd)
    assert mock.commands == [] and mock.state.mouth == 0
    assert mock.wait_for(lambda m: not m.host_open)
    assert mock.line_speed() == 38400  # the host let go: the board's line is back to a fresh port's


def _lit(img: np.ndarray) -> np.ndarray:
    return (img[..., 2] > 128) & (img[..., 1] < 100)


def _mouth_shape(img: np.ndarray) -> str:
    """Classify the lit mouth pixels: where the corners sit against the centre, or an open ring."""
    x0, y0, x1, y1 = draw.box("M")
    ys, xs = np.nonzero(_lit(img)[y0:y1 + 1, x0:x1 + 1])
    w, h = x1 - x0, y1 - y0
    outer = (xs < 0.12 * w) | (xs > 0.88 * w)
    centre = (xs > 0.45 * w) & (xs < 0.55 * w)
    if not centre.any():
        return "dark"
    cy = ys[centre]
    if cy.min() < 0.25 * h and cy.max() > 0.75 * h and not ((cy > 0.4 * h) & (cy < 0.6 * h)).any():
        return "open"
    if not outer.any():
        return "straight" if cy.max() - cy.min() < 0.15 * h else "other"
    corners, middle = ys[outer].mean(), cy.mean()
    if corners < middle - 0.2 * h:
        return "smile"
    if corners > middle + 0.2 * h:
        return "frown"
    return "other"


def _brow_inner_minus_outer(img: np.ndarray, part: str) -> float:
    """How much lower (pixels) the brow's inner end is than its outer end (robot seen from the front)."""
    x0, y0, x1, y1 = draw.box(part)
    ys, xs = np.nonzero(_lit(img)[y0:y1 + 1, x0:x1 + 1])
    w = x1 - x0
    left_end, right_end = ys[xs < 0.15 * w].mean(), ys[xs > 0.85 * w].mean()
    # R is on the viewer's left (inner end at its right), L on the viewer's right
    return float(right_end - left_end) if part == "R" else float(left_end - right_end)


@pytest.mark.parametrize(
    ("expression", "mouth"),
    [
        (Expression.NEUTRAL, "straight"),
        (Expression.HAPPY, "smile"),
        (Expression.SAD, "frown"),
        (Expression.ANGER, "frown"),
        (Expression.SURPRISE, "open"),
    ],
    ids=lambda v: v.name.lower() if isinstance(v, Expression) else v,
)
def test_picture_of_each_category_shows_what_the_segments_mean(
    mock: IcubFaceMock, open_icub, spec_faces, expression: Expression, mouth: str
) -> None:
    drv = open_icub(port=mock.path)
    drv.show(expression)
    n = len(spec_faces[expression.name.lower()])
    assert mock.wait_for(lambda m: len(m.commands) == n)
    img = mock.render()
    assert _mouth_shape(img) == mouth
    for part in ("L", "R"):
        slope = _brow_inner_minus_outer(img, part)
        if expression == Expression.ANGER:
            assert slope > 10, "angry brows: inner ends down"
        else:
            assert abs(slope) < 10, "flat or arched brows are level end to end"
    if expression == Expression.SURPRISE:
        for part in ("L", "R"):
            x0, y0, x1, y1 = draw.box(part)
            ys, _ = np.nonzero(_lit(img)[y0:y1 + 1, x0:x1 + 1])
            assert ys.min() < 0.2 * (y1 - y0), "surprised brows: a high arch"


def test_worried_brows_and_eyelids_in_the_picture() -> None:
    img = draw.render(0x04, 0x04, 0x00, 0x70)
    assert _brow_inner_minus_outer(img, "L") < -10 and _brow_inner_minus_outer(img, "R") < -10
    assert _mouth_shape(img) == "dark"  # bits 0x40/0x80 and 0 light nothing
    assert _mouth_shape(draw.render(0, 0, 0xC0, None)) == "dark"
    cx, cy, r = draw.layout()["boxes"]["eye_L"]
    grey = lambda im: int(((im[cy - r:cy + r, cx - 3:cx + 3] == 90).all(axis=2)).sum())  # noqa: E731
    assert grey(draw.render(2, 2, 8, 0x70)) == 0  # open: no lid
    assert grey(draw.render(2, 2, 8, 0x38)) > 0  # half: the lid covers the upper half
    assert grey(draw.render(2, 2, 8, 0x00)) > grey(draw.render(2, 2, 8, 0x38))


def test_text_picture_of_happy_and_sad() -> None:
    happy = draw.render_text(0x02, 0x02, 0x0B, 0x70).splitlines()
    sad = draw.render_text(0x02, 0x02, 0x38, 0x38).splitlines()
    assert happy[-1] == "L=02 R=02 M=0B S=70" and sad[-1] == "L=02 R=02 M=38 S=38"
    mouth_h, mouth_s = happy[-6:-1], sad[-6:-1]
    assert "\\" in mouth_h[0] and "/" in mouth_h[0] and "_" in mouth_h[2] and not mouth_h[4].strip()
    assert not mouth_s[0].strip() and "/" in mouth_s[4] and "\\" in mouth_s[4]


def _readline(proc: subprocess.Popen, timeout: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    if not sel.select(timeout):
        raise AssertionError("ferhal-mock printed nothing")
    return proc.stdout.readline().strip()


def test_cli_prints_the_pty_keeps_a_link_and_draws_png(tmp_path: Path, open_icub) -> None:
    link, png_dir = tmp_path / "ttyICUB", tmp_path / "png"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ferhal.firmware_mocks.cli", "icub-face", "--link", str(link),
         "--png-dir", str(png_dir), "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        path = _readline(proc, 20)
        assert path.startswith("/dev/pts/") and os.path.realpath(link) == path
        drv = open_icub(port=str(link))
        drv.show("happy")
        deadline = time.monotonic() + 10
        shape = None
        while time.monotonic() < deadline:
            img = cv2.imread(str(png_dir / "face.png"))
            if img is not None and (shape := _mouth_shape(img)) == "smile":
                break
            time.sleep(0.02)
        assert shape == "smile"
        drv.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert not link.exists()


def test_cli_cannot_start_exits_nonzero_with_a_reason(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    proc = subprocess.run(
        [sys.executable, "-m", "ferhal.firmware_mocks.cli", "icub-face", "--png-dir", str(blocker / "sub")],
        capture_output=True, text=True, timeout=30,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip().startswith("ferhal-mock icub-face: cannot start:")


_NOT_A_START = bytes(b for b in range(256) if b not in b"LRMS")


@given(
    st.lists(st.tuples(st.sampled_from("LRMS"), st.integers(0, 255), st.binary(max_size=4)), max_size=20),
    st.integers(1, 7),
)
def test_parser_recovers_every_command_between_garbage(items, chunk) -> None:
    # garbage that cannot start a command is skipped, whatever the chunking
    stream, want = b"", []
    for part, code, junk in items:
        junk = bytes(_NOT_A_START[b % len(_NOT_A_START)] for b in junk)
        stream += junk + f"{part}{code:02X}".encode()
        want.append((part, code))
    parser = CommandParser()
    got = []
    for i in range(0, len(stream), chunk):
        got += parser.feed(stream[i:i + chunk])[0]
    assert got == want
