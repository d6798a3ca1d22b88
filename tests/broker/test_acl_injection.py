"""CVE-2017-7650 class: a client id or user name holding '+', '#' or '/' must not widen a %c / %u ACL
pattern. The same checks run on mosquitto 2.0.11 (fixed in 1.4.12) as the reference."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest
from broker_helpers import (
    MOSQUITTO,
    BrokerProc,
    _stop,
    _wait_listening,
    broker_command,
    check_ferhal_log,
    free_port,
    retry_port,
)

from ferhal.broker.auth import Acl, set_password
from ferhal.broker.config import AclRule

FERHAL_ACL = """
[acl.default]
publish = ["dev/%c/#"]
subscribe = ["dev/%c/#"]
[acl.anonymous]
publish = ["dev/%c/#"]
subscribe = ["dev/%c/#"]
"""


def _mosquitto_acl(tmp: Path) -> BrokerProc:
    port = free_port()
    acl = tmp / "acl"
    acl.write_text("pattern readwrite dev/%c/#\n")
    conf = tmp / "mosq.conf"
    # as root, mosquitto drops to user mosquitto before reading the ACL file, which lies in a private folder
    as_root = "user root\n" if os.geteuid() == 0 else ""
    conf.write_text(f"{as_root}listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\nacl_file {acl}\n")
    logf = tmp / "mosq.log"
    with open(logf, "wb") as fh:
        proc = subprocess.Popen([MOSQUITTO, "-c", str(conf)], stdout=fh, stderr=subprocess.STDOUT)
    b = BrokerProc("mosquitto", port, proc, logf)
    _wait_listening(b, port)
    return b


def _ferhal_acl(tmp: Path) -> BrokerProc:
    port = free_port()
    cfg = tmp / "acl.toml"
    cfg.write_text(FERHAL_ACL)
    logf = tmp / "ferhal.log"
    with open(logf, "wb") as fh:
        proc = subprocess.Popen(broker_command() + ["--port", str(port), "-v", "--config", str(cfg)],
                                stdout=fh, stderr=subprocess.STDOUT)
    b = BrokerProc("ferhal", port, proc, logf)
    _wait_listening(b, port)
    return b


@pytest.fixture(params=["ferhal", "mosquitto"])
def acl_broker(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[BrokerProc]:
    if request.param == "mosquitto" and not os.path.exists(MOSQUITTO):
        pytest.skip("mosquitto is not installed")
    b = retry_port(lambda: _ferhal_acl(tmp_path) if request.param == "ferhal" else _mosquitto_acl(tmp_path))
    yield b
    _stop(b)
    check_ferhal_log(b)


def test_client_id_hash_gains_no_subscription(acl_broker, paho_factory) -> None:
    bob = paho_factory(acl_broker.port, client_id="bobsdevice")
    bob.connect()
    assert bob.subscribe(("dev/bobsdevice/#", 1)) == [1]
    spy = paho_factory(acl_broker.port, client_id="#")
    spy.connect()
    codes = spy.subscribe(("dev/bobsdevice/#", 1))
    if acl_broker.name == "ferhal":
        assert codes == [0x80]
    bob.publish("dev/bobsdevice/state", b"secret", qos=1)
    assert bob.expect(1)[0].payload == b"secret"
    # A SUBACK round trip: anything routed to the spy before it has been received before it (TCP order).
    spy.subscribe(("dev/bobsdevice/more", 0))
    assert spy.messages.empty()


def test_client_id_plus_cannot_publish_to_another_device(acl_broker, paho_factory) -> None:
    bob = paho_factory(acl_broker.port, client_id="bobsdevice")
    bob.connect()
    assert bob.subscribe(("dev/bobsdevice/#", 1)) == [1]
    evil = paho_factory(acl_broker.port, client_id="+")
    evil.connect()
    evil.publish("dev/bobsdevice/cmd", b"open the door", qos=1)  # acknowledged, must be dropped
    bob.publish("dev/bobsdevice/marker", b"marker", qos=1)
    assert bob.until_marker("dev/bobsdevice/marker") == []


def test_client_id_with_slash_cannot_reach_deeper() -> None:
    """'%c' with '/' in the id would name another device's sub-tree: the pattern is denied for it."""
    acl = Acl({}, AclRule(publish=["dev/%c/cmd"], subscribe=["dev/%c/#"]), None)
    assert acl.can_publish(None, "alice", "dev/alice/cmd")
    assert not acl.can_publish(None, "bob/cmd", "dev/bob/cmd/cmd")
    assert not acl.can_subscribe(None, "bob/x", "dev/bob/x/#")
    for bad in ("#", "+", "a/b", "a+", "a#"):
        assert not acl.can_subscribe(None, bad, "dev/" + bad + "/#") and not acl.can_publish(None, bad, "dev/x/cmd")
    user_acl = Acl({}, AclRule(publish=["home/%u/#"], subscribe=["home/%u/#"]), None)
    assert user_acl.can_publish("alice", "c1", "home/alice/x")
    assert not user_acl.can_subscribe("#", "c1", "home/#")
    assert not user_acl.can_publish("+", "c1", "home/bob/x")
    assert not user_acl.can_publish("bob/x", "c1", "home/bob/x/y")
    # patterns without a substitution are unaffected by odd ids
    plain = Acl({}, AclRule(publish=["lab/#"], subscribe=["lab/#"]), None)
    assert plain.can_publish(None, "#", "lab/a") and plain.can_subscribe(None, "+", "lab/#")


def test_substituted_text_is_not_substituted_again() -> None:
    """A user name holding '%c' (or a client id holding '%u') is literal text: one pass over the pattern, as
    mosquitto's ACL substitution does, so user 'eve%c' with client id 'x' is not user 'evex'."""
    acl = Acl({}, AclRule(publish=["home/%u/#", "dev/%c/%u"], subscribe=["home/%u/#"]), None)
    assert acl.can_publish("eve%c", "x", "home/eve%c/a")
    assert not acl.can_publish("eve%c", "x", "home/evex/a")
    assert not acl.can_subscribe("eve%c", "x", "home/evex/#")
    assert acl.can_publish("bob", "id%u", "dev/id%u/bob")
    assert not acl.can_publish("bob", "id%u", "dev/idbob/bob")


@pytest.mark.parametrize("user", ["+", "#", "a/b", "al+ce", "bo#"])
def test_passwd_refuses_wildcard_user_names(tmp_path: Path, user: str) -> None:
    f = tmp_path / "users"
    r = subprocess.run(broker_command() + ["passwd", str(f), user], input="pw\n", text=True,
                       capture_output=True, timeout=60)
    assert r.returncode == 2
    assert "user name" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not f.exists()


@pytest.mark.parametrize("anonymous_by", ["no users file", "allow_anonymous"])
def test_non_loopback_host_with_anonymous_access_warns(tmp_path: Path, anonymous_by: str) -> None:
    logf = tmp_path / "log"
    extra: list[str] = []
    if anonymous_by == "allow_anonymous":
        set_password(tmp_path / "users", "alice", "pw")
        (tmp_path / "b.toml").write_text('[auth]\nusers_file = "users"\nallow_anonymous = true\n')
        extra = ["--config", str(tmp_path / "b.toml")]
    def start() -> BrokerProc:
        port = free_port()
        with open(logf, "wb") as fh:
            proc = subprocess.Popen(broker_command() + ["--host", "0.0.0.0", "--port", str(port), *extra],
                                    stdout=fh, stderr=subprocess.STDOUT)
        b = BrokerProc("ferhal", port, proc, logf)
        try:
            _wait_listening(b, port)
        finally:
            _stop(b)
        return b

    retry_port(start)
    text = logf.read_text()
    assert "WARNING" in text and "anonymous" in text and "users_file" in text


@pytest.mark.parametrize("where", ["loopback", "users file"])
def test_no_warning_without_network_anonymous_access(tmp_path: Path, where: str) -> None:
    logf = tmp_path / "log"
    extra: list[str] = []
    if where == "users file":
        set_password(tmp_path / "users", "alice", "pw")
        (tmp_path / "b.toml").write_text('[auth]\nusers_file = "users"\n')
        extra = ["--host", "0.0.0.0", "--config", str(tmp_path / "b.toml")]
    def start() -> BrokerProc:
        port = free_port()
        with open(logf, "wb") as fh:
            proc = subprocess.Popen(broker_command() + ["--port", str(port), *extra], stdout=fh,
                                    stderr=subprocess.STDOUT)
        b = BrokerProc("ferhal", port, proc, logf)
        try:
            _wait_listening(b, port)
        finally:
            _stop(b)
        return b

    retry_port(start)
    assert "anonymous" not in logf.read_text()
