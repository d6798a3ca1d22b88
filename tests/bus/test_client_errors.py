"""The bus client's user-visible errors, each provoked and its one-line message checked (ferhal/bus/client.py).

Option checks come before any connection (a dead port: nothing may be reached); the rest use a real broker.
"""

from __future__ import annotations

import pytest

import ferhal
from ferhal import ConfigError
from ferhal.bus import BusError


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"timeout": 0}, "timeout 0 must be positive seconds"),
        ({"timeout": -1.5}, "timeout -1.5 must be positive seconds"),
        ({"reconnect_min": 0}, "reconnect delays 0..30.0 must satisfy 0 < min <= max"),
        ({"reconnect_min": 5, "reconnect_max": 1}, "reconnect delays 5..1 must satisfy 0 < min <= max"),
        ({"queue_size": 0}, "queue_size 0 must be at least 1"),
        ({"max_queued": 0}, "max_queued 0 must be at least 1 (QoS 1/2 publishes held by the client)"),
        ({"keepalive": 0}, "keepalive 0 must be 1..65535 seconds"),
        ({"keepalive": 65536}, "keepalive 65536 must be 1..65535 seconds"),
    ],
)
def test_bad_connect_options_are_config_errors(dead_port, kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError) as info:
        ferhal.connect(f"mqtt://127.0.0.1:{dead_port()}", **kwargs)
    assert str(info.value) == message


def test_bounds_of_the_options_are_accepted_up_to_the_connection(dead_port) -> None:
    # keepalive 1 and 65535, queue sizes of 1: valid, so the error is the unreachable broker, not the option
    port = dead_port()
    for kwargs in ({"keepalive": 1}, {"keepalive": 65535}, {"queue_size": 1, "max_queued": 1},
                   {"reconnect_min": 2, "reconnect_max": 2}):
        with pytest.raises(BusError, match=f"^cannot reach broker mqtt://127.0.0.1:{port}"):
            ferhal.connect(f"mqtt://127.0.0.1:{port}", timeout=2, **kwargs)


def test_a_ca_file_needs_mqtts(dead_port, tmp_path) -> None:
    ca = tmp_path / "ca.pem"
    ca.write_text("not used")
    port = dead_port()
    with pytest.raises(ConfigError) as info:
        ferhal.connect(f"mqtt://127.0.0.1:{port}", ca_file=str(ca))
    assert str(info.value) == f"ca_file {str(ca)!r} given for mqtt://127.0.0.1:{port}: a CA file needs an mqtts:// URL"


def test_status_arguments_are_checked(broker) -> None:
    with ferhal.connect(broker.url, node="checker") as bus:
        with pytest.raises(ConfigError) as info:
            bus.set_status(7)
        assert str(info.value) == "status state 7 is invalid: 0 offline, 1 online, 2 fault"
        with pytest.raises(ConfigError, match=r"must be a string of at most 256 UTF-8 bytes$"):
            bus.set_status(1, "é" * 129)  # 258 bytes
        bus.set_status(1, "é" * 128)  # exactly 256 bytes: fine
        with pytest.raises(ConfigError, match=r"^qos 3 is invalid: MQTT QoS is 0, 1 or 2$"):
            bus.publish("x", b"", qos=3)
        with pytest.raises(ConfigError, match=r"^qos -1 is invalid: MQTT QoS is 0, 1 or 2$"):
            bus.subscribe("x", lambda *a: None, qos=-1)


def test_a_closed_bus_says_so_and_names_the_topic(broker) -> None:
    bus = ferhal.connect(broker.url)
    bus.close()
    with pytest.raises(BusError) as info:
        bus.publish("ferhal/x", b"")
    assert str(info.value) == f"bus to {broker.url} is closed: cannot publish on 'ferhal/x'"
    with pytest.raises(BusError) as info:
        bus.subscribe("ferhal/#", lambda *a: None)
    assert str(info.value) == f"bus to {broker.url} is closed: cannot subscribe to 'ferhal/#'"
