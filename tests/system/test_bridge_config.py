"""A bad ``[[bridge]]`` section is a configuration error: one line naming the setting, exit 2, nothing started."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

GOOD_TOPIC = '[[bridge.topics]]\npattern = "lab/#"\n'


@pytest.mark.parametrize(("section", "words"), [
    ('[[bridge]]\nname = "b"\nremote = "mqtt://10.0.0.2"\n' + GOOD_TOPIC + 'direction = "sideways"\n',
     "direction = 'sideways': must be one of out, in, both"),
    ('[[bridge]]\nname = "b"\nremote = "http://10.0.0.2"\n' + GOOD_TOPIC, "remote"),
    ('[[bridge]]\nname = "b"\nremote = "mqtt://10.0.0.2"\n' + GOOD_TOPIC + "qos = 3\n", "qos = 3"),
    ('[[bridge]]\nname = "b"\nremote = "mqtt://10.0.0.2"\n', "topics is required"),
    ('[[bridge]]\nname = "b"\nremote = "mqtt://10.0.0.2"\ncolour = 1\n' + GOOD_TOPIC, "colour is not a known setting"),
    ('[[bridge]]\nname = "b"\nremote = "mqtt://10.0.0.2"\n' + GOOD_TOPIC + 'local_prefix = "a/#/"\n',
     "local_prefix"),
])
def test_bad_bridge_section_is_exit_2(section: str, words: str, tmp_path: Path) -> None:
    conf = tmp_path / "broker.toml"
    conf.write_text(section)
    r = subprocess.run([sys.executable, "-m", "ferhal.broker.cli", "--port=0", f"--config={conf}"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ferhal-broker: config ") and words in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_bridge_refused_by_its_own_broker_is_exit_2(tmp_path: Path) -> None:
    """With a users file and no anonymous clients, a bridge without ``local`` credentials cannot start: one line."""
    users = tmp_path / "users.txt"
    subprocess.run([sys.executable, "-m", "ferhal.broker.cli", "passwd", str(users), "alice"], input="pw\n",
                   text=True, check=True, timeout=30)
    conf = tmp_path / "broker.toml"
    conf.write_text(f'[auth]\nusers_file = "{users}"\nallow_anonymous = false\n'
                    '[[bridge]]\nname = "b"\nremote = "mqtt://127.0.0.1:9"\n' + GOOD_TOPIC)
    r = subprocess.run([sys.executable, "-m", "ferhal.broker.cli", "--port=0", f"--config={conf}"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("ferhal-broker: ")]
    assert len(errors) == 1 and "[[bridge]] b: cannot connect to this broker" in errors[0], r.stderr
    assert "set local = " in errors[0] and "Traceback" not in r.stderr


def _bridges(broker_url: str, *remotes: str) -> list:
    from ferhal.broker.bridge import parse_bridges

    local = broker_url
    return parse_bridges([
        {"name": f"b{i}", "remote": remote, "local": local, "topics": [{"pattern": "lab/#"}]}
        for i, remote in enumerate(remotes)
    ])


def test_a_bridge_that_fails_part_way_closes_what_it_opened(broker, tmp_path: Path, monkeypatch) -> None:
    """A remote side that cannot even be set up (its CA file is missing) after the local side connected: the
    local connection is closed again, and bridges started before it in the same call are stopped too."""
    from ferhal.broker import bridge as bridge_mod
    from ferhal.errors import ConfigError

    started: list = []
    real_start = bridge_mod.Bridge.start

    def recording_start(self):  # type: ignore[no-untyped-def]
        started.append(self)
        return real_start(self)

    monkeypatch.setattr(bridge_mod.Bridge, "start", recording_start)
    missing = tmp_path / "no-such-ca.pem"
    cfgs = _bridges(broker.url, broker.url, f"mqtts://127.0.0.1:1?ca={missing}")
    with pytest.raises(ConfigError, match="no-such-ca.pem"):
        bridge_mod.start_bridges(cfgs, None)
    assert [b.cfg.name for b in started] == ["b0", "b1"]
    good, bad = started
    assert good.local.closed and good.remote.closed  # the bridge that had started is stopped
    assert bad.local is not None and bad.local.closed  # the failing one's local side is not left connected
