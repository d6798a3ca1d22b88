"""The driver against the mock board through a real pseudo-terminal."""

from __future__ import annotations

import fcntl
import random
import struct
import termios
import threading
from pathlib import Path

import pytest
import serial

import ferhal
from ferhal import DriverError, Expression
from ferhal.drivers.icub_face_serial import FAULT, ONLINE, IcubFaceDriver
from ferhal.firmware_mocks.icub_face import IcubFaceMock


def test_open_driver_returns_a_driver(mock: IcubFaceMock, open_icub) -> None:
    drv = open_icub(port=mock.path)
    assert isinstance(drv, ferhal.drivers.Driver)
    state, detail = drv.status
    assert state == ONLINE and mock.path in detail and "9600 7E1" in detail


@pytest.mark.parametrize("expression", list(Expression), ids=lambda e: e.name.lower())
def test_every_category_sends_exactly_the_mapping_bytes_in_order(
    mock: IcubFaceMock, open_icub, spec_faces, expression: Expression
) -> None:
    drv = open_icub(port=mock.path)
    drv.show(expression)
    want = spec_faces[expression.name.lower()]
    # a positive control: a marker expression after it, so a stray extra command would show before the marker
    # (fear = raw L04 R04 M66; after disgust's L01 R01 M66 only L04 R04 differ; after fear, happy is the marker)
    marker, marker_cmds = {"fear": ("happy", ["L02", "R02", "M0B", "S70"]),
                           "disgust": ("fear", ["L04", "R04"])}.get(expression.name.lower(),
                                                                   ("fear", ["L04", "R04", "M66"]))
    drv.show(marker)
    assert mock.wait_for(lambda m: len(m.commands) >= len(want) + len(marker_cmds))
    assert mock.commands == want + marker_cmds
    assert b"".join(e.raw for e in mock.log) == "".join(want + marker_cmds).encode("ascii")
    assert mock.bytes_received == 3 * len(want + marker_cmds)
    assert not mock.errors


def test_second_show_sends_only_changed_parts(mock: IcubFaceMock, open_icub) -> None:
    drv = open_icub(port=mock.path)
    drv.show(Expression.HAPPY)
    drv.show("sad")  # only the mouth differs from happy
    drv.show(Expression.SAD)  # nothing differs
    drv.show(0)  # neutral: mouth only; eyelids untouched
    drv.show("surprise")
    want = ["L02", "R02", "M0B", "S70", "M38", "M08", "L08", "R08", "M16"]
    assert mock.wait_for(lambda m: len(m.commands) >= len(want))
    assert mock.state.codes == {"L": 0x08, "R": 0x08, "M": 0x16, "S": 0x70}
    drv.show("fear")  # the marker (raw L04 R04 M66): anything resent after surprise would come before it
    assert mock.wait_for(lambda m: len(m.commands) >= len(want) + 3)
    assert mock.commands == [*want, "L04", "R04", "M66"]


def test_driver_asks_the_tty_for_9600_7e1_no_flow_control_dtr_on(
    mock: IcubFaceMock, open_icub, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[list] = []
    real_tcsetattr = termios.tcsetattr
    ioctls: list[tuple[int, bytes]] = []
    real_ioctl = fcntl.ioctl

    def spy_tcsetattr(fd, when, attrs):  # type: ignore[no-untyped-def]
        calls.append(list(attrs))
        return real_tcsetattr(fd, when, attrs)

    def spy_ioctl(fd, request, arg=0, *rest):  # type: ignore[no-untyped-def]
        ioctls.append((request, arg if isinstance(arg, bytes) else b""))
        return real_ioctl(fd, request, arg, *rest)

    monkeypatch.setattr(termios, "tcsetattr", spy_tcsetattr)
    monkeypatch.setattr(fcntl, "ioctl", spy_ioctl)
    drv = open_icub(port=mock.path)
    assert calls, "the driver never configured the tty"
    iflag, oflag, cflag, lflag, ispeed, ospeed, _cc = calls[-1]
    assert cflag & termios.CSIZE == termios.CS7
    assert cflag & termios.PARENB and not cflag & termios.PARODD
    assert not cflag & termios.CSTOPB
    assert not cflag & termios.CRTSCTS
    assert not iflag & (termios.IXON | termios.IXOFF | termios.IXANY)
    assert not oflag & termios.OPOST  # raw output
    assert not lflag & (termios.ICANON | termios.ECHO)
    assert ispeed == ospeed == termios.B9600
    dtr = struct.pack("I", termios.TIOCM_DTR)
    assert (termios.TIOCMBIS, dtr) in ioctls, ioctls
    # and the board (which sees the real tty) agrees on the speed
    drv.show("happy")
    assert mock.wait_for(lambda m: len(m.commands) == 4)
    assert mock.line_speed() == 9600


def test_loaded_emotions_ini_changes_the_bytes(mock: IcubFaceMock, open_icub, old_ini: Path) -> None:
    drv = open_icub(port=mock.path, emotions=str(old_ini))
    drv.show("anger")  # old files have ang = 01 01 0B
    drv.show("happy")  # and hap eyelids 50h
    drv.show("fear")  # the marker: raw L04 R04 M66
    want = ["L01", "R01", "M0B", "L02", "R02", "S50", "L04", "R04", "M66"]
    assert mock.wait_for(lambda m: len(m.commands) >= len(want))
    assert mock.commands == want


def test_mapping_file_and_eyelids_off(mock: IcubFaceMock, open_icub, tmp_path: Path) -> None:
    mapping = tmp_path / "mine.toml"
    mapping.write_text('[happy]\nemotion = "evi"\nparts = "LRMS"\n')
    drv = open_icub(port=mock.path, mapping=str(mapping), eyelids=False)
    drv.show("happy")
    drv.show("surprise")
    drv.show("fear")  # the marker: raw L04 R04 M66
    want = ["L01", "R01", "M0B", "L08", "R08", "M16", "L04", "R04", "M66"]
    assert mock.wait_for(lambda m: len(m.commands) >= len(want))
    assert mock.commands == want
    assert mock.state.eyelids is None


def test_unplug_is_reported_and_replug_restores_the_face(mock: IcubFaceMock, open_icub, tmp_path: Path,
                                                         wait_until) -> None:
    link = str(tmp_path / "ttyICUB")
    drv = open_icub(port=link)
    drv.show("happy")
    assert mock.wait_for(lambda m: len(m.commands) == 4)
    first_path = mock.path
    mock.unplug()
    assert wait_until(lambda: drv.status[0] == FAULT)
    assert link in drv.status[1] and "lost" in drv.status[1]
    drv.show("sad")  # while the device is away: remembered, not raised
    assert drv.status[0] == FAULT
    other = IcubFaceMock()  # take a pty number so the board's next node is a different one
    other.start()
    try:
        mock.clear_log()
        new_path = mock.plug()  # a power-cycled board: blank
        assert new_path != first_path
        assert mock.wait_for(lambda m: m.state.codes == {"L": 0x02, "R": 0x02, "M": 0x38, "S": 0x70})
        assert wait_until(lambda: drv.status[0] == ONLINE)
        assert mock.commands == ["L02", "R02", "M38", "S70"]  # the whole wanted face, in order
        drv.show("surprise")
        assert mock.wait_for(lambda m: len(m.commands) == 7)
        assert mock.commands[4:] == ["L08", "R08", "M16"]
    finally:
        other.close()


def test_stalled_board_times_out_writes_and_is_restored(mock: IcubFaceMock, open_icub, wait_until) -> None:
    drv = open_icub(port=mock.path, gap=0, write_timeout=0.2)
    mock.stall()  # the board stops reading: the pty fills up and writes block
    n = 0
    while drv.status[0] != FAULT and n < 200_000:
        drv.show("happy" if n % 2 else "sad")
        n += 1
    assert drv.status[0] == FAULT and "write failed" in drv.status[1] and "timeout" in drv.status[1].lower()
    drv.show("surprise")  # remembered while the port is down
    mock.resume()
    assert mock.wait_for(lambda m: m.state.codes == {"L": 0x08, "R": 0x08, "M": 0x16, "S": 0x70}, timeout=10)
    assert wait_until(lambda: drv.status[0] == ONLINE)
    assert drv.stats["losses"] == 1 and drv.stats["reconnects"] == 1


def test_recreated_device_is_noticed_without_a_show(mock: IcubFaceMock, open_icub, tmp_path: Path) -> None:
    drv = open_icub(port=str(tmp_path / "ttyICUB"))
    drv.show("contempt")
    assert mock.wait_for(lambda m: len(m.commands) == 3)
    for _ in range(2):
        mock.recreate()  # blank board, new node, link moved
        assert mock.state.codes == {"L": 0, "R": 0, "M": 0, "S": None}
        assert mock.wait_for(lambda m: m.state.codes == {"L": 0x01, "R": 0x09, "M": 0xE9, "S": None})
    assert drv.stats["reconnects"] == 2 and drv.stats["losses"] == 2


def test_reconnecting_gives_up_after_the_configured_attempts(mock: IcubFaceMock, open_icub, tmp_path: Path,
                                                             wait_until) -> None:
    drv = open_icub(port=str(tmp_path / "ttyICUB"), reconnect_attempts=2, reconnect_maximum=0.05)
    mock.unplug()
    assert wait_until(lambda: "gave up after 2 reconnect attempts" in drv.status[1])
    assert drv.status[0] == FAULT
    drv.show("happy")  # still accepted (remembered), nothing to write to
    assert drv.face == {"L": 0x02, "R": 0x02, "M": 0x0B, "S": 0x70}


def test_periodic_full_refresh(mock: IcubFaceMock, open_icub) -> None:
    drv = open_icub(port=mock.path, refresh=0.1)
    drv.show("happy")
    assert mock.wait_for(lambda m: len(m.commands) >= 12)
    assert mock.commands[:12] == ["L02", "R02", "M0B", "S70"] * 3
    assert drv.stats["refreshes"] >= 2


def test_no_refresh_means_silence_after_the_change(mock: IcubFaceMock, open_icub) -> None:
    drv = open_icub(port=mock.path)
    drv.show("happy")
    drv.show("happy")
    drv.show("sad")  # a marker: if anything had been resent it would come before this
    assert mock.wait_for(lambda m: len(m.commands) >= 5)
    assert mock.commands == ["L02", "R02", "M0B", "S70", "M38"]


def test_concurrent_shows_never_interleave_commands(mock: IcubFaceMock, open_icub) -> None:
    drv = open_icub(port=mock.path, gap=0)
    rng = random.Random(7)
    plans = [[rng.choice(list(Expression)) for _ in range(40)] for _ in range(4)]
    threads = [threading.Thread(target=lambda p=p: [drv.show(e) for e in p]) for p in plans]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    want = drv.face
    assert mock.wait_for(lambda m: {k: v for k, v in m.state.codes.items() if v is not None} == want)
    assert not mock.errors
    assert mock.bytes_received == drv.stats["bytes"]


def test_wrong_baud_is_seen_as_garbled(mock: IcubFaceMock, open_icub) -> None:
    drv = open_icub(port=mock.path, baud=19200)
    assert "19200 7E1" in drv.status[1]
    drv.show("happy")
    assert mock.wait_for(lambda m: m.errors["garbled"] >= 12)
    assert mock.commands == []
    assert mock.state.codes == {"L": 0, "R": 0, "M": 0, "S": None}
    assert "19200" in mock.log[0].note


def test_mock_at_another_speed_garbles_the_default_driver(tmp_path: Path, open_icub) -> None:
    with IcubFaceMock(baud=19200) as board:
        drv = open_icub(port=board.path)
        drv.show("sad")
        assert board.wait_for(lambda m: m.errors["garbled"] >= 9)
        assert board.commands == []


def test_open_errors(open_icub, tmp_path: Path) -> None:
    with pytest.raises(DriverError, match="cannot open"):
        open_icub(port=str(tmp_path / "nothing-here"))
    with pytest.raises(ferhal.ConfigError, match="port: required"):
        ferhal.open_driver("icub")
    with pytest.raises(ferhal.ConfigError, match="unknown option"):
        ferhal.open_driver("icub", port="loop://", colour="red")
    with pytest.raises(ferhal.ConfigError, match="baudrate"):
        ferhal.open_driver("icub", port="loop://", baud=-5)
    with pytest.raises(ferhal.ConfigError, match="refresh"):
        ferhal.open_driver("icub", port="loop://", refresh=0)


def test_a_restarted_driver_opens_the_same_running_board(mock: IcubFaceMock) -> None:
    for expression in ("happy", "sad", "happy"):
        resets = mock.line_resets
        with IcubFaceDriver(mock.path, backoff=None) as drv:
            drv.show(expression)
            assert drv.status[0] == ONLINE
            assert mock.wait_for(lambda m, e=expression: m.state.mouth == (0x0B if e == "happy" else 0x38))
        # like a board after its host closed the port: the line is fresh again before the next open
        assert mock.wait_for(lambda m, n=resets: m.line_resets > n)


def test_closed_driver_rejects_show_and_is_offline(mock: IcubFaceMock) -> None:
    with IcubFaceDriver(mock.path) as drv:
        drv.show("fear")
    assert drv.status[0] == 0
    with pytest.raises(DriverError, match="closed"):
        drv.show("fear")
    drv.close()  # idempotent


def test_any_pyserial_url_works(open_icub) -> None:
    drv = open_icub(port="loop://", watch=False)
    drv.show("disgust")
    port: serial.SerialBase = drv._ser  # the loopback hands our bytes back
    assert port.read(9) == b"L01R01M66"
