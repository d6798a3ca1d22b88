"""Fixtures for the YARP tests: the mock name server and face (no YARP installed needed), closing helpers."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from ferhal.firmware_mocks.icub_yarp import IcubYarpMock
from ferhal.firmware_mocks.yarp_names import YarpNameServer


@pytest.fixture
def names() -> Iterator[YarpNameServer]:
    """A mock YARP name server on a free loopback port."""
    server = YarpNameServer(port=0).start()
    try:
        yield server
    finally:
        server.close()


@pytest.fixture
def server(names: YarpNameServer) -> str:
    """The mock name server as HOST:PORT."""
    return f"127.0.0.1:{names.port}"


@pytest.fixture
def face(names: YarpNameServer) -> Iterator[IcubYarpMock]:
    """The YARP face mock (emotionInterface + raw port) registered with ``names``."""
    mock = IcubYarpMock(("127.0.0.1", names.port)).start()
    try:
        yield mock
    finally:
        mock.close()

