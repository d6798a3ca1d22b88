"""The iCub driver's user-visible errors and its close path, each provoked and its message checked."""

from __future__ import annotations

import pytest

import ferhal
from ferhal import ConfigError, DriverError
from ferhal.drivers.icub_face_serial import OFFLINE, Backoff, LineSettings
from ferhal.firmware_mocks.icub_face import IcubFaceMock


def test_show_after_close_is_a_driver_error_and_close_is_idempotent(mock: IcubFaceMock, open_icub) -> None:
    drv = open_icub(port=mock.path)
    drv.show("happy")
    assert mock.wait_for(lambda m: len(m.commands) == 4)
    drv.close()
    drv.close()
    assert drv.status[0] == OFFLINE
    with pytest.raises(DriverError) as info:
        drv.show("sad")
    assert str(info.value) == f"serial port {mock.path}: driver is closed"


def test_backoff_doubles_up_to_its_maximum() -> None:
    b = Backoff(initial=0.05, maximum=0.5)
    assert [b.delay(n) for n in range(1, 7)] == pytest.approx([0.05, 0.1, 0.2, 0.4, 0.5, 0.5])
    assert Backoff(initial=1, maximum=1).delay(1000) == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"initial": 0}, "reconnect delays 0..2.0: need 0 < initial <= maximum"),
        ({"initial": 3, "maximum": 2}, "reconnect delays 3..2: need 0 < initial <= maximum"),
        ({"attempts": 0}, "reconnect attempts = 0: must be >= 1 or None (forever)"),
    ],
)
def test_bad_backoff(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        Backoff(**kwargs)
    assert str(info.value) == message


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"baudrate": 0}, "baudrate = 0: must be a positive integer (the board uses 9600)"),
        ({"baudrate": True}, "baudrate = True: must be a positive integer (the board uses 9600)"),
        ({"bytesize": 9}, "bytesize = 9: must be 5, 6, 7 or 8 (the board uses 7)"),
        ({"parity": "X"}, "parity = 'X': must be one of N, E, O, M, S (the board uses E)"),
        ({"stopbits": 3}, "stopbits = 3: must be 1, 1.5 or 2 (the board uses 1)"),
        ({"write_timeout": 0}, "write_timeout = 0: must be a positive number of seconds"),
        ({"poll": -1}, "poll = -1: must be a positive number of seconds"),
        ({"gap": 1.5}, "gap = 1.5: must be 0..1 seconds (the reference uses 0.001)"),
    ],
)
def test_bad_line_settings(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        LineSettings(**kwargs)
    assert str(info.value) == message


def test_line_defaults_are_hardware_md() -> None:
    # docs/HARDWARE.md §2: 9600 baud, 7 data bits, even parity, 1 stop bit, no RTS/CTS, no XON/XOFF, DTR on, 1 ms gap
    line = LineSettings()
    assert (line.baudrate, line.bytesize, line.parity, line.stopbits) == (9600, 7, "E", 1)
    assert (line.rtscts, line.xonxoff, line.dtr, line.gap) == (False, False, True, 0.001)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({}, "port: required (a device path or pyserial URL such as /dev/ttyACM0 or loop://)"),
        ({"port": ""}, "port = '': must be a "),
        ({"port": "loop://", "refresh": 0}, "refresh = 0: must be a positive number of seconds or None"),
        ({"port": "loop://", "colour": "red"}, "icub driver: unknown option(s) colour: allowed are "),
    ],
)
def test_bad_driver_options(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        ferhal.open_driver("icub", **kwargs)
    assert str(info.value).startswith(message), str(info.value)
