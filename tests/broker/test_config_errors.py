"""ferhal-broker's config file errors: each rule of ferhal/broker/config.py provoked, and its one-line message.

Pure functions (no broker process): a TOML file in tmp_path is read with load_config, and each message must
name the file, the setting, the value and the rule, as the broker prints it before exiting 2.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from ferhal.broker.config import BrokerConfig, load_config
from ferhal.errors import ConfigError


def _load(tmp_path: Path, text: str) -> BrokerConfig:
    path = tmp_path / "broker.toml"
    path.write_text(text, encoding="utf-8")
    return load_config(path)


def _message(tmp_path: Path, text: str) -> str:
    with pytest.raises(ConfigError) as err:
        _load(tmp_path, text)
    return str(err.value)


# (TOML text, the message after "config PATH: ")
RULES = [
    ('host = " "', "host: ' ' is empty; give an address (0.0.0.0 for every interface)"),
    ("port = 65536", "port: 65536 is not in 0..65535"),
    ("port = -1", "port: -1 is not in 0..65535"),
    ("[tls]\nport = 70000", "tls.port: 70000 is not in 0..65535"),
    ("[tls]\nport = -1", "tls.port: -1 is not in 0..65535"),
    ("[limits]\nmax_packet_size = 0", "limits.max_packet_size: 0 must be at least 1"),
    ("[limits]\nmax_connections = 0", "limits.max_connections: 0 must be at least 1"),
    ("[limits]\nmax_queued_messages = 0", "limits.max_queued_messages: 0 must be at least 1"),
    ("[limits]\nmax_inflight = 0", "limits.max_inflight: 0 must be at least 1"),
    ("[limits]\nmax_retained = 0", "limits.max_retained: 0 must be at least 1"),
    ("[limits]\nmax_sessions = -3", "limits.max_sessions: -3 must be at least 1"),
    ("[limits]\nmax_subscriptions = 0", "limits.max_subscriptions: 0 must be at least 1"),
    ("[limits]\nmax_packet_size = 268435461", "limits.max_packet_size: 268435461 is over MQTT's 268435460"),
    ("[limits]\nmax_inflight = 65536", "limits.max_inflight: 65536 must be at most 65535"),
    ("[limits]\nmax_pending = 0", "limits.max_pending: 0 must be at least 1"),
    ("[limits]\nwrite_stall_timeout = 0", "limits.write_stall_timeout: 0 must be > 0"),
    ("[limits]\nwrite_stall_timeout = -1.5", "limits.write_stall_timeout: -1.5 must be > 0"),
    ("[limits]\nconnect_timeout = 0", "limits.connect_timeout: 0 must be > 0"),
    ("[sys]\ninterval = -1", "sys.interval: -1 must be >= 0 (0 disables $SYS)"),
    ('[persistence]\nmode = "always"', "persistence.mode: 'always' is not one of off, interval, sync"),
    ('[persistence]\nmode = "sync"', "persistence.mode = 'sync' needs persistence.path (a folder)"),
    ('[persistence]\nmode = "interval"', "persistence.mode = 'interval' needs persistence.path (a folder)"),
    ("[persistence]\ninterval_s = 0", "persistence.interval_s: 0 must be > 0"),
    ("[persistence]\nmax_bytes = 65535", "persistence.max_bytes: 65535 must be at least 65536"),
    ('[tls]\ncertfile = "c.pem"', "tls: certfile and keyfile must be given together"),
    ('[tls]\nkeyfile = "k.pem"', "tls: certfile and keyfile must be given together"),
    ("plain = false", "plain: false needs [tls] certfile/keyfile, or the broker has no listener"),
    # the file's layout
    ("limits = 5", "[limits] must be a table"),
    ("[limits]\nmax_speed = 5", "limits.max_speed is not a known setting"),
    ("colour = 5", "colour is not a known setting"),
    ('port = "1883"', "port = '1883' has the wrong type"),
    ("port = true", "port = True has the wrong type"),
    ("plain = 1", "plain = 1 has the wrong type"),
    ('[limits]\nconnect_timeout = "5"', "limits.connect_timeout = '5' has the wrong type"),
    ("[sys]\ninterval = true", "sys.interval = True has the wrong type"),
    # ACLs
    ("acl = 5", "[acl] must be a table"),
    ("[acl]\nowner = 5", "acl.owner is not known (allowed: default, anonymous, users)"),
    ("[acl]\nusers = 5", "[acl.users] must be a table of users"),
    ("[acl]\ndefault = 5", "acl.default: must be a table with publish/subscribe lists"),
    ("[acl.anonymous]\nread = []", "acl.anonymous.read: unknown key (allowed: publish, subscribe)"),
    ('[acl.default]\npublish = "a/#"', "acl.default.publish: 'a/#' must be a list of non-empty topic filters"),
    ('[acl.default]\nsubscribe = [""]', "acl.default.subscribe: [''] must be a list of non-empty topic filters"),
    ("[acl.default]\nsubscribe = [1]", "acl.default.subscribe: [1] must be a list of non-empty topic filters"),
    ("[acl.users]\nbob = 5", "acl.users.bob: must be a table with publish/subscribe lists"),
]


@pytest.mark.parametrize("text, rule", RULES, ids=[r for _, r in RULES])
def test_each_rule_names_the_file_the_setting_and_the_value(tmp_path: Path, text: str, rule: str) -> None:
    assert _message(tmp_path, text) == f"config {tmp_path / 'broker.toml'}: {rule}"


def test_the_limits_themselves_are_accepted(tmp_path: Path) -> None:
    """Positive controls of the bounds above: each limit's own value loads."""
    cfg = _load(tmp_path, "port = 65535\nplain = true\n[tls]\nport = 0\n[limits]\nmax_packet_size = 268435460\n"
                          "max_inflight = 65535\nmax_pending = 1\nwrite_stall_timeout = 0.001\nconnect_timeout = 1\n"
                          "[sys]\ninterval = 0\n[persistence]\nmax_bytes = 65536\ninterval_s = 0.01\n")
    assert (cfg.port, cfg.tls_port, cfg.max_packet_size, cfg.max_inflight) == (65535, 0, 268435460, 65535)
    assert (cfg.sys_interval, cfg.persistence_max_bytes, cfg.persistence) == (0, 65536, "off")
    cfg = _load(tmp_path, 'port = 0\n[persistence]\npath = "store"\nmode = "interval"\n'
                          '[tls]\ncertfile = "c.pem"\nkeyfile = "k.pem"\n[acl]\n')
    assert cfg.persistence == "interval" and cfg.persistence_path == (tmp_path / "store").resolve()
    assert cfg.tls_enabled and cfg.tls_keyfile == (tmp_path / "k.pem").resolve()
    assert cfg.acl_users == {} and cfg.acl_enabled  # an empty [acl] table: ACLs on, no user has a rule
    cfg = _load(tmp_path, '[acl.users.bob]\npublish = ["a/#"]\n[acl.default]\nsubscribe = ["b/+"]\n')
    assert cfg.acl_users["bob"].publish == ["a/#"] and cfg.acl_default.subscribe == ["b/+"] and cfg.acl_enabled


def test_unreadable_and_malformed_files(tmp_path: Path) -> None:
    missing = tmp_path / "missing.toml"
    with pytest.raises(ConfigError, match=rf"^config {re.escape(str(missing))}: cannot read \(No such file or "
                                          r"directory\)$"):
        load_config(missing)
    with pytest.raises(ConfigError, match=rf"^config {re.escape(str(tmp_path))}: cannot read \(Is a directory\)$"):
        load_config(tmp_path)
    text = _message(tmp_path, "port = \n")
    assert text.startswith(f"config {tmp_path / 'broker.toml'}: not valid TOML (") and "line 1" in text, text


def test_validate_alone_names_the_field_without_a_file() -> None:
    with pytest.raises(ConfigError, match=r"^port: 70000 is not in 0\.\.65535$"):
        BrokerConfig(port=70000).validate()
    assert BrokerConfig().validate().port == 1883
