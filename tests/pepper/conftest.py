"""Fixtures for the Pepper tests: an ALLeds mock on a free loopback port, drivers that get closed."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

# qi is in the test extra (pyproject.toml): a missing or broken libqi must fail here, not skip every
# Pepper test unnoticed (the system tests need it too, without a skip)
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock

DEADLINE = 10.0


def wait_until(predicate: Callable[[], Any], timeout: float = DEADLINE, step: float = 0.01) -> Any:
    """Poll ``predicate`` until it is truthy or the deadline passes; returns its last value."""
    end = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > end:
            return value
        time.sleep(step)


@pytest.fixture
def mock() -> Iterator[NaoqiLedsMock]:
    m = NaoqiLedsMock(port=0)
    m.start()
    try:
        yield m
    finally:
        m.stop()


@pytest.fixture
def open_pepper() -> Iterator[Callable[..., Any]]:
    """``open_pepper(url=..., **options)``: ferhal.open_driver('pepper', ...), closed after the test."""
    import ferhal

    opened: list[Any] = []

    def _open(**kwargs: Any) -> Any:
        kwargs.setdefault("backoff", (0.05, 0.4))
        kwargs.setdefault("timeout", 3.0)
        d = ferhal.open_driver("pepper", **kwargs)
        opened.append(d)
        return d

    yield _open
    for d in opened:
        d.close()
