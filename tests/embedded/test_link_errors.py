"""ferhal-link's device errors, provoked for real (a missing device, a pty whose other end is gone, a closed
port, a CAN interface that does not exist) and each message checked."""

from __future__ import annotations

import os
import time
import tty
from pathlib import Path

import pytest

from ferhal import ConfigError, DriverError
from ferhal.link import CanDevice, SerialDevice
from ferhal.protocol import State, StatusMessage


def test_a_missing_serial_device_is_named(tmp_path: Path) -> None:
    where = str(tmp_path / "ttyNOPE")
    with pytest.raises(DriverError, match=rf"^cannot open serial port '{where}': .*No such file or directory"):
        SerialDevice(where)


def test_an_unknown_url_scheme_is_named() -> None:
    # a permanent configuration error (exit 2, never retried), not a device that is away
    with pytest.raises(ConfigError, match=r"^serial port 'nosuch://x': invalid URL, protocol 'nosuch' not known"):
        SerialDevice("nosuch://x")


def test_reading_a_port_that_was_closed_says_which_port() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    dev = SerialDevice(name)
    try:
        dev.port.close()  # what a vanished port looks like to the reader
        with pytest.raises(DriverError, match=rf"^read from {name} failed: "):
            dev.recv(0.1)
        with pytest.raises(DriverError, match=rf"^write to {name} failed: "):
            dev.send(StatusMessage(state=State.ONLINE, source="t", seq=1, stamp=1))
        dev.close()  # closing twice (a vanished port) is quiet
    finally:
        os.close(master)
        os.close(slave)


def test_a_pty_whose_board_side_closed_fails_the_read() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    dev = SerialDevice(name)
    os.close(slave)
    os.close(master)  # the board hung up: reads on the host side fail with EIO
    try:
        deadline = time.monotonic() + 10
        with pytest.raises(DriverError, match=rf"^read from {name} failed: "):
            while time.monotonic() < deadline:
                dev.recv(0.05)
    finally:
        dev.close()


def test_a_missing_can_interface_is_named() -> None:
    with pytest.raises(DriverError, match=r"^cannot open CAN socketcan:ferhalnope0: "):
        CanDevice(interface="socketcan", channel="ferhalnope0", rx_id=0x700, tx_id=0x701)
