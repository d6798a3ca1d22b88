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
        ({"heartbeat": -1}, "heartbeat -1 must be a number of seconds >= 0 (0: no heartbeat)"),
        ({"heartbeat": float("inf")}, "heartbeat inf must be a number of seconds >= 0 (0: no heartbeat)"),
        ({"heartbeat": float("nan")}, "heartbeat nan must be a number of seconds >= 0 (0: no heartbeat)"),
        ({"max_pixels": 0}, "max_pixels 0 must be a whole number of pixels >= 1"),
        ({"max_pixels": 1.5}, "max_pixels 1.5 must be a whole number of pixels >= 1"),
        ({"max_pixels": True}, "max_pixels True must be a whole number of pixels >= 1"),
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


def test_a_host_that_does_not_resolve_is_named() -> None:
    url = "mqtt://no-such-broker.invalid:1883"  # RFC 2606: .invalid never resolves
    with pytest.raises(BusError) as info:
        ferhal.connect(url, timeout=5)
    assert str(info.value).startswith(f"cannot resolve broker host 'no-such-broker.invalid' of {url}: "), info.value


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


def test_set_status_needs_a_node(broker) -> None:
    with ferhal.connect(broker.url) as bus:
        with pytest.raises(ConfigError) as info:
            bus.set_status(1)
        assert str(info.value) == "set_status needs a node name: connect(url, node='...')"


def _oversized(kind: int) -> bytes:
    """A valid message of more than 4096 bytes: an unknown key 64 holding a 5000-byte string (docs/PROTOCOL.md §4)."""
    common = bytes.fromhex("00") + bytes((kind,)) + bytes.fromhex("01 00 02 00 03 61 78")  # kind, seq 0, stamp 0, "x"
    body = bytes.fromhex("0a 01") if kind == 1 else bytes.fromhex("18 1e 01")  # category 1 / state 1
    return bytes.fromhex("a6") + common + body + bytes.fromhex("18 40 59 13 88") + b"\x00" * 5000


@pytest.mark.parametrize("kind, size, words", [(1, 5017, "an expression message"), (3, 5018, "a status message")])
def test_an_oversized_small_message_on_another_topic_is_undecodable(broker, closing, caplog, wait_for,
                                                                    kind: int, size: int, words: str) -> None:
    import logging

    caplog.set_level(logging.WARNING, logger="ferhal.bus")
    bus = closing(ferhal.connect(broker.url))
    got: list[object] = []
    bus.subscribe("other/#", lambda topic, msg: got.append(msg))
    payload = _oversized(kind)
    assert len(payload) == size  # 17 or 18 bytes of map around the 5000
    with ferhal.connect(broker.url) as pub:
        pub.publish("other/big", payload, qos=1)
        pub.publish("other/small", bytes.fromhex("a5 00 03 01 00 02 00 03 61 78 18 1e 01"), qos=1)  # control
    wait_for(lambda: got, 10, "the small status after the big one")
    assert len(got) == 1 and bus.stats.undecodable == 1
    lines = [r.getMessage() for r in caplog.records if "undecodable" in r.getMessage()]
    assert lines == [f"undecodable payload ({size} bytes) on 'other/big': {words} may be at most 4096 bytes "
                     "[1 so far]"], lines


def test_a_closed_bus_says_so_and_names_the_topic(broker) -> None:
    bus = ferhal.connect(broker.url)
    bus.close()
    with pytest.raises(BusError) as info:
        bus.publish("ferhal/x", b"")
    assert str(info.value) == f"bus to {broker.url} is closed: cannot publish on 'ferhal/x'"
    with pytest.raises(BusError) as info:
        bus.subscribe("ferhal/#", lambda *a: None)
    assert str(info.value) == f"bus to {broker.url} is closed: cannot subscribe to 'ferhal/#'"
