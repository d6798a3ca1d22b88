"""What the Pepper driver says: one INFO line per colour change shown, a stable status while retrying."""

from __future__ import annotations

import logging

from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock

from .conftest import wait_until

DRIVER_LOG = "ferhal.drivers.pepper_leds"


def test_one_info_line_per_expression_shown_with_the_group_colours(mock: NaoqiLedsMock, open_pepper,
                                                                   caplog) -> None:
    caplog.set_level(logging.INFO, logger="ferhal")
    d = open_pepper(url=mock.url, fade=0.0)
    caplog.clear()
    d.show("happy")  # docs/HARDWARE.md §3: happy is green, sad blue
    d.show("happy")  # the same colour again: no call, no line
    d.show("sad")
    assert wait_until(lambda: mock.colour("ChestLeds") == 0x0000FF)
    lines = [r.getMessage() for r in caplog.records if r.name == DRIVER_LOG and r.levelno == logging.INFO]
    assert lines == ["happy: FaceLeds #00ff00, ChestLeds #00ff00", "sad: FaceLeds #0000ff, ChestLeds #0000ff"]


def test_status_stays_the_same_while_reconnecting(mock: NaoqiLedsMock, open_pepper, caplog) -> None:
    caplog.set_level(logging.DEBUG, logger="ferhal")
    d = open_pepper(url=mock.url, fade=0.0, backoff=(0.02, 0.08))
    mock.stop()
    assert wait_until(lambda: d.stats["connect_failures"] >= 2)
    first = d.status
    assert wait_until(lambda: d.stats["connect_failures"] >= 8)
    assert d.status == first, (first, d.status)  # one change for the outage, not one per attempt
    assert first[0] == 2 and mock.url in first[1] and first[1].endswith("retrying every 0.08 s"), first
    loud = [r for r in caplog.records if r.name == DRIVER_LOG and r.levelno >= logging.INFO]
    assert loud == [], [r.getMessage() for r in loud]  # ferhal-drive logs the status change, once
