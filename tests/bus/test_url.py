"""Broker URL parsing and topic rules: pure, no broker needed."""

from __future__ import annotations

import pytest

import ferhal
from ferhal.bus import BrokerURL, check_node, check_pattern, check_topic, matches, parse_url, status_topic


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("mqtt://127.0.0.1:1883", BrokerURL(scheme="mqtt", host="127.0.0.1", port=1883)),
        ("mqtt://localhost", BrokerURL(scheme="mqtt", host="localhost", port=1883)),
        ("mqtts://broker.lab", BrokerURL(scheme="mqtts", host="broker.lab", port=8883)),
        ("MQTT://Host:42", BrokerURL(scheme="mqtt", host="host", port=42)),
        ("mqtt://[::1]:1884", BrokerURL(scheme="mqtt", host="::1", port=1884)),
        ("mqtt://bob:s3cret@h:1",
         BrokerURL(scheme="mqtt", host="h", port=1, username="bob", password="s3cret")),
        ("mqtt://bob:p%40ss%3A@h",
         BrokerURL(scheme="mqtt", host="h", port=1883, username="bob", password="p@ss:")),
        ("mqtt://bob@h", BrokerURL(scheme="mqtt", host="h", port=1883, username="bob")),
        ("mqtts://h:8884?ca=/etc/ca.pem",
         BrokerURL(scheme="mqtts", host="h", port=8884, ca_file="/etc/ca.pem")),
        ("mqtt://h/", BrokerURL(scheme="mqtt", host="h", port=1883)),
    ],
)
def test_good_urls(url: str, expected: BrokerURL) -> None:
    assert parse_url(url) == expected


def test_str_hides_the_password() -> None:
    u = parse_url("mqtt://bob:s3cret@h:1")
    assert "s3cret" not in str(u) and str(u) == "mqtt://bob@h:1"
    assert parse_url("mqtts://h").tls and not parse_url("mqtt://h").tls


@pytest.mark.parametrize(
    ("url", "says"),
    [
        ("", "empty"),
        ("127.0.0.1:1883", "no scheme"),
        ("http://h:80", "scheme 'http'"),
        ("tcp://h:1883", "scheme 'tcp'"),
        ("mqtt://:1883", "no host"),
        ("mqtt://h:0", "out of range"),
        ("mqtt://h:70000", "port"),
        ("mqtt://h:abc", "port must be an integer"),
        ("mqtt://h:", "empty"),
        ("mqtt://h:1883/topic", "path '/topic'"),
        ("mqtt://h:1883#x", "fragment"),
        ("mqtt://:pw@h", "needs a user name"),
        ("mqtt://h?ca=/x", "only meaningful with mqtts"),
        ("mqtts://h?cafile=/x", "query key 'cafile' is unknown"),
        ("mqtts://h?ca=", "non-empty"),
    ],
)
def test_bad_urls_are_config_errors_that_say_why(url: str, says: str) -> None:
    with pytest.raises(ferhal.ConfigError, match="broker URL") as info:
        parse_url(url)
    assert says in str(info.value)
    assert isinstance(info.value, ferhal.FerhalError)


def test_connect_rejects_a_bad_url_before_touching_the_network() -> None:
    with pytest.raises(ferhal.ConfigError, match="scheme 'http'"):
        ferhal.connect("http://127.0.0.1:1883", node="x")


def test_topics_and_filters() -> None:
    assert status_topic("icub-driver") == "ferhal/status/icub-driver"
    for bad in ("", "a/+", "a/#", "a\x00b"):
        with pytest.raises(ferhal.ConfigError):
            check_topic(bad)
    for good in ("#", "+", "a/+/c", "a/#", "+/+", "ferhal/status/+"):
        assert check_pattern(good) == good
    for bad in ("", "a/#/c", "a#", "a/b+", "#/a"):
        with pytest.raises(ferhal.ConfigError, match="topic filter"):
            check_pattern(bad)
    assert matches("ferhal/+/icub", "ferhal/expressions/icub")
    assert not matches("ferhal/+", "ferhal/expressions/icub")
    assert matches("ferhal/#", "ferhal")
    assert not matches("#", "$SYS/broker/uptime")


@pytest.mark.parametrize("node", ["", "Upper", "has space", "a" * 33, "slash/no"])
def test_node_names_are_protocol_sources(node: str) -> None:
    with pytest.raises(ferhal.ConfigError, match="node"):
        check_node(node)
    assert check_node("icub.face_1-a") == "icub.face_1-a"


@pytest.mark.parametrize(
    "url",
    [
        "mqtt://bob:s3cret@h:99999",
        "mqtt://bob:s3cret@h:1/path",
        "mqtt://bob:s3cret@h:1?ca=x",
        "mqtt://bob:s3cret@h:",
        "mqtt://:s3cret@h:1",
        "http://bob:s3cret@h:1",
    ],
)
def test_errors_and_repr_never_show_the_password(url: str) -> None:
    # the error messages quoted the URL as given, password and all; repr() showed it too
    with pytest.raises(ferhal.ConfigError) as info:
        parse_url(url)
    assert "s3cret" not in str(info.value) and "***" in str(info.value)
    assert "s3cret" not in repr(parse_url("mqtt://bob:s3cret@h:1"))
