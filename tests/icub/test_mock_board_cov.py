"""The mock face board's lifecycle and odd inputs: bad speeds, replugging, stalls, a host that goes away, the CLI."""

from __future__ import annotations

import logging
import os
import selectors
import signal
import subprocess
import sys
import termios
import threading
import time
import tty
from pathlib import Path

import pytest

from ferhal.firmware_mocks.icub_face import CommandParser, IcubFaceMock


def _host(path: str) -> int:
    """Open the slave as a host program would (raw, 9600 baud) without the driver."""
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    attrs = termios.tcgetattr(fd)
    attrs[4] = attrs[5] = termios.B9600
    termios.tcsetattr(fd, termios.TCSANOW, attrs)
    return fd


def _readline(proc: subprocess.Popen, timeout: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    if not sel.select(timeout):
        raise AssertionError("ferhal-mock printed nothing")
    return proc.stdout.readline().rstrip("\n")


def test_parser_drops_a_part_letter_followed_by_a_non_hex_byte_at_once() -> None:
    parser = CommandParser()
    got, dropped = parser.feed(b"Lx")  # only two bytes: the 'x' already shows 'L' starts no command
    assert got == [] and dropped == b"Lx"
    got, dropped = parser.feed(b"M")  # a lone part letter waits for more
    assert got == [] and dropped == b""
    got, dropped = parser.feed(b"0")  # 'M0' could still be a command
    assert got == [] and dropped == b""
    got, dropped = parser.feed(b"B")
    assert got == [("M", 0x0B)] and dropped == b""
    assert parser.garbage == 2


def test_a_speed_termios_cannot_set_is_refused() -> None:
    with pytest.raises(ValueError, match=r"^baud = 1234: not a standard termios speed$"):
        IcubFaceMock(baud=1234)


def test_plugging_twice_is_an_error_and_replugging_can_keep_the_face(tmp_path: Path) -> None:
    link = tmp_path / "ttyICUB"
    with IcubFaceMock(link=link) as board:
        first = board.path
        assert board.generation == 1 and os.path.realpath(link) == first
        with pytest.raises(RuntimeError, match="already plugged in"):
            board.plug()
        fd = _host(first)
        try:
            os.write(fd, b"L08R08M16")
            assert board.wait_for(lambda m: m.state.mouth == 0x16)
        finally:
            os.close(fd)
        second = board.recreate(reset=False)  # a new node, power kept: the face stays
        assert board.generation == 2 and os.path.realpath(link) == second == board.path
        assert board.state.codes == {"L": 8, "R": 8, "M": 0x16, "S": None}
        board.recreate()  # powered off and on: nothing lit
        assert board.generation == 3
        assert board.state.codes == {"L": 0, "R": 0, "M": 0, "S": None}


def test_after_unplug_there_is_no_line_and_close_twice_is_harmless(tmp_path: Path) -> None:
    link = tmp_path / "ttyICUB"
    board = IcubFaceMock(link=link).start()
    assert board.line_speed() == 38400  # a fresh pty's speed, before any host set one
    board.unplug()
    assert board.path is None and board.line_speed() is None and not link.exists()
    board.unplug()
    board.resume()  # nothing to read from: stays stopped
    assert board.line_speed() is None
    board.close()
    board.close()
    assert board.path is None


def test_a_stalled_board_reads_nothing_until_it_resumes(mock: IcubFaceMock) -> None:
    fd = _host(mock.path)
    try:
        os.write(fd, b"M0B")
        assert mock.wait_for(lambda m: m.commands == ["M0B"])  # positive control: it reads
        mock.stall()
        mock.stall()  # already stalled: no-op
        os.write(fd, b"L01")
        assert not mock.wait_for(lambda m: len(m.commands) > 1, timeout=0.5)
        assert mock.commands == ["M0B"]
        mock.resume()
        mock.resume()  # already reading: no second reader
        assert mock.wait_for(lambda m: m.commands == ["M0B", "L01"])
        os.write(fd, b"R01")
        assert mock.wait_for(lambda m: m.commands == ["M0B", "L01", "R01"])
    finally:
        os.close(fd)
    assert mock.commands == ["M0B", "L01", "R01"]


def test_a_failing_display_hook_does_not_stop_the_board(tmp_path: Path, caplog) -> None:
    seen: list[int] = []

    def hook(board: IcubFaceMock) -> None:
        seen.append(board.state.mouth)
        raise RuntimeError("display gone")

    caplog.set_level(logging.ERROR, logger="ferhal.firmware_mocks.icub_face")
    with IcubFaceMock(on_change=hook) as board:
        fd = _host(board.path)
        try:
            os.write(fd, b"M0B")
            assert board.wait_for(lambda m: m.state.mouth == 0x0B)
            os.write(fd, b"M38")
            assert board.wait_for(lambda m: m.state.mouth == 0x38)
        finally:
            os.close(fd)
    assert seen[-1] == 0x38 and 0x0B in seen
    assert any(r.message == "on_change hook failed" for r in caplog.records)


def test_render_text_shows_the_codes_the_board_holds(mock: IcubFaceMock) -> None:
    assert mock.render_text().splitlines()[-1] == "L=00 R=00 M=00 S=??"
    fd = _host(mock.path)
    try:
        os.write(fd, b"L02R02M0BS70")
        assert mock.wait_for(lambda m: m.state.eyelids == 0x70)
    finally:
        os.close(fd)
    text = mock.render_text().splitlines()
    assert text[-1] == "L=02 R=02 M=0B S=70"
    assert "( o )" in text[4]  # 70h: the eyes wide open


def _stalled_with_host_state(board: IcubFaceMock) -> int:
    """Stop the reader and claim a host is there, so the test thread plays the reader's part."""
    board.stall()
    with board._cond:
        board._host_open = True
    return board._master


def test_host_gone_with_a_new_host_already_writing_reads_its_bytes(mock: IcubFaceMock) -> None:
    fd = _host(mock.path)
    try:
        master = _stalled_with_host_state(mock)
        os.write(fd, b"M16")
        time.sleep(0.2)  # the bytes reach the master side
        mock._host_gone(master)  # the port looked closed, but a host reopened it and wrote meanwhile
        assert mock.commands == ["M16"] and mock.host_open and mock.line_resets == 0
    finally:
        os.close(fd)


def test_host_gone_with_a_silent_host_changes_nothing(mock: IcubFaceMock) -> None:
    fd = _host(mock.path)
    try:
        master = _stalled_with_host_state(mock)
        mock._host_gone(master)  # a host holds the port but has nothing to say: not a reset
        assert mock.line_resets == 0 and not mock.host_open and mock.line_speed() == 9600
    finally:
        os.close(fd)


def test_host_gone_resets_the_line_to_a_fresh_port(mock: IcubFaceMock) -> None:
    fd = _host(mock.path)
    assert mock.line_speed() == 9600
    os.close(fd)
    master = _stalled_with_host_state(mock)
    mock._host_gone(master)
    assert mock.line_resets == 1 and mock.line_speed() == 38400
    mock._host_gone(master)  # already known to be gone: counted once
    assert mock.line_resets == 1


def test_host_gone_when_the_line_cannot_be_reset_logs_and_counts_nothing(
    mock: IcubFaceMock, monkeypatch, caplog
) -> None:
    def refuse(*_a: object) -> None:
        raise termios.error(22, "Invalid argument")

    caplog.set_level(logging.DEBUG, logger="ferhal.firmware_mocks.icub_face")
    master = _stalled_with_host_state(mock)
    monkeypatch.setattr(termios, "tcsetattr", refuse)
    mock._host_gone(master)
    assert mock.line_resets == 0
    assert any("cannot reset the line settings" in r.getMessage() for r in caplog.records)


def test_cli_text_mode_prints_the_face_after_each_change() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "ferhal.firmware_mocks.icub_face", "--text", "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(line.rstrip("\n") for line in proc.stdout), daemon=True)
    try:
        path = _readline(proc, 20)  # before the reader thread: nothing else is printed until a host writes
        assert path.startswith("/dev/pts/")
        reader.start()
        fd = _host(path)
        try:
            os.write(fd, b"M38")
            deadline = time.monotonic() + 20
            while not any(x.startswith("L=") for x in list(lines)) and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            os.close(fd)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        reader.join(10)
        err = proc.stderr.read()
        proc.stderr.close()
    assert proc.returncode == 0, err
    assert "L=00 R=00 M=38 S=??" in lines
    assert not any(x.startswith("link ") for x in lines)  # no --link, no link line


def test_cli_at_a_speed_termios_cannot_set_exits_1() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ferhal.firmware_mocks.icub_face", "--baud", "1234"],
        capture_output=True, text=True, timeout=30,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip() == "ferhal-mock icub-face: cannot start: baud = 1234: not a standard termios speed"
