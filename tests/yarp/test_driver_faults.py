"""The icub-yarp driver's loss, reconnect-failure and close paths, each with its status text (drivers/icub_yarp).

The face and the name server are the YARP mocks (firmware_mocks/icub_yarp.py, yarp_names.py); the port names
are docs/YARP.md's defaults.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

import ferhal
from ferhal.drivers.icub_face_serial import Backoff
from ferhal.errors import ConfigError, DriverError
from ferhal.firmware_mocks.icub_yarp import IcubYarpMock
from ferhal.firmware_mocks.yarp_names import YarpNameServer
from ferhal.protocol import State

DEADLINE = 10.0
EMOTIONS = "/icub/face/emotions/in"
RAW = "/icub/face/raw/in"


def _until(cond: Callable[[], object], what: str) -> None:
    end = time.monotonic() + DEADLINE
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.02)


def test_closed_driver_refuses_shows_and_close_is_idempotent(face: IcubYarpMock, server: str) -> None:
    d = ferhal.open_driver("icub-yarp", yarp_server=server)
    assert d.status[0] == State.ONLINE and d.status[1].startswith(f"YARP port {EMOTIONS} at 127.0.0.1:")
    assert d.status[1].endswith(f"(emotionInterface RPC, name server 127.0.0.1:{server.rsplit(':', 1)[1]})")
    d.close()
    d.close()
    assert d.status == (State.OFFLINE, f"YARP port {EMOTIONS} closed")
    with pytest.raises(DriverError) as err:
        d.show("happy")
    assert str(err.value) == f"YARP port {EMOTIONS}: driver is closed"


def test_unknown_option_lists_the_allowed_ones(server: str) -> None:
    with pytest.raises(ConfigError) as err:
        ferhal.open_driver("icub-yarp", yarp_server=server, colour="red")
    assert str(err.value) == ("icub-yarp driver: unknown option(s) colour: allowed are backoff, commands, emotions, "
                              "eyelids, mapping, mode, poll, port, timeout, yarp_server")


@pytest.mark.parametrize("mode, port", [("emotions", EMOTIONS), ("raw", RAW)])
def test_a_send_to_a_dead_port_is_a_loss_then_reconnect_fails_while_it_is_away(
        face: IcubYarpMock, names: YarpNameServer, server: str, mode: str, port: str) -> None:
    d = ferhal.open_driver("icub-yarp", yarp_server=server, mode=mode, poll=30.0,
                           backoff=Backoff(initial=0.05, maximum=0.05))
    try:
        d.show("happy")
        _until(lambda: d.stats["messages"] >= 1, "the first message")
        sent = d.stats["messages"]
        face.vanish()  # the module dies and is unregistered; the driver's poll (30 s) has not noticed
        for expression in ("sad", "anger", "fear", "surprise"):  # a write to the closed socket fails
            d.show(expression)
            if d.status[0] == State.FAULT:
                break
        _until(lambda: d.status[0] == State.FAULT, "the loss")
        assert d.stats["losses"] == 1 and d.stats["messages"] >= sent
        # then the reconnect asks the name server, which no longer knows the port
        _until(lambda: "reconnect failed" in d.status[1], "a failed reconnect")
        state, detail = d.status
        assert state == State.FAULT
        assert detail.startswith(f"YARP port {port} lost (") and f"{port} is not registered" in detail, detail
        face.restart()
        _until(lambda: d.status[0] == State.ONLINE, "the restarted module")
        assert d.stats["reconnects"] == 1
    finally:
        d.close()
