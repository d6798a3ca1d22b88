"""Fixtures for the iCub tests: a mock face board on a real pty, and drivers that are always closed."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

import ferhal
from ferhal.firmware_mocks.icub_face import IcubFaceMock

#: docs/HARDWARE.md §2, "Category -> face", with the emotion table filled in (the spec, written out by hand)
SPEC_FACES: dict[str, list[str]] = {
    "neutral": ["L02", "R02", "M08"],
    "happy": ["L02", "R02", "M0B", "S70"],
    "sad": ["L02", "R02", "M38"],
    "surprise": ["L08", "R08", "M16"],
    "fear": ["L04", "R04", "M66"],
    "disgust": ["L01", "R01", "M66"],
    "anger": ["L01", "R01", "M38"],
    "contempt": ["L01", "R09", "ME9"],
}

#: an older robot's file, as icub-main once shipped it: ang and evi swapped, eyelids 50h
OLD_EMOTIONS_INI = """\
//number of facial expressions
emotions 10

//configuration of facial expressions
//index name Left-Eyebrow(HEX) Right-Eyebrow(HEX) Mouth(HEX) Eyelids(% open)
//index starts at 1

E1   neu 02h 02h 08h 38h
E2   ta1 **h **h 08h **h
E3   ta2 **h **h 16h **h
E4   hap 02h 02h 0Bh 50h
E5   sad 02h 02h 38h 38h
E6   sur 08h 08h 16h 38h
E7   evi 01h 01h 38h 50h
E8   ang 01h 01h 0Bh 50h
E9   shy 04h 04h 38h 50h
E10  cun 04h 01h 38h 38h

"""


@pytest.fixture
def mock(tmp_path: Path) -> Iterator[IcubFaceMock]:
    """A face board on a fresh pty, published through a symlink ``tmp_path/ttyICUB``."""
    board = IcubFaceMock(link=tmp_path / "ttyICUB")
    board.start()
    try:
        yield board
    finally:
        board.close()


@pytest.fixture
def open_icub() -> Iterator[Callable[..., Any]]:
    """``open_icub(port=..., **options)`` via ``ferhal.open_driver``; every driver is closed afterwards."""
    drivers: list[Any] = []

    def _open(**kwargs: Any) -> Any:
        kwargs.setdefault("reconnect_initial", 0.02)
        kwargs.setdefault("reconnect_maximum", 0.2)
        drv = ferhal.open_driver("icub", **kwargs)
        drivers.append(drv)
        return drv

    yield _open
    for drv in drivers:
        drv.close()


def _wait_until(predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.fixture
def wait_until() -> Callable[..., bool]:
    """``wait_until(predicate, timeout=10)``: poll a driver-side condition with a deadline."""
    return _wait_until


@pytest.fixture
def spec_faces() -> dict[str, list[str]]:
    """docs/HARDWARE.md's category -> commands table."""
    return {k: list(v) for k, v in SPEC_FACES.items()}


@pytest.fixture
def old_ini(tmp_path: Path) -> Path:
    """An old robot's emotions.ini (ang/evi swapped, eyelids 50h) on disk."""
    path = tmp_path / "emotions.ini"
    path.write_text(OLD_EMOTIONS_INI, encoding="ascii")
    return path
