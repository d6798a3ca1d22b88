"""yarp.conf lookup: YARP_CONFIG_HOME, then XDG_CONFIG_HOME/yarp, then ~/.config/yarp; namespaces."""

from __future__ import annotations

from pathlib import Path

import pytest

from ferhal.errors import ConfigError
from ferhal.yarp import NameServer, conf_path, find_server, namespace, parse_server


def test_yarp_config_home_wins(tmp_path: Path) -> None:
    (tmp_path / "y").mkdir()
    (tmp_path / "y" / "yarp.conf").write_text("10.0.0.5 10042 yarp\n")
    (tmp_path / "x" / "yarp").mkdir(parents=True)
    (tmp_path / "x" / "yarp" / "yarp.conf").write_text("10.0.0.6 10043 yarp\n")
    env = {"YARP_CONFIG_HOME": str(tmp_path / "y"), "XDG_CONFIG_HOME": str(tmp_path / "x"), "HOME": str(tmp_path)}
    assert find_server(env) == NameServer("10.0.0.5", 10042)


def test_xdg_then_home(tmp_path: Path) -> None:
    (tmp_path / "x" / "yarp").mkdir(parents=True)
    (tmp_path / "x" / "yarp" / "yarp.conf").write_text("10.0.0.6 10043 yarp\n")
    assert find_server({"XDG_CONFIG_HOME": str(tmp_path / "x"), "HOME": "/nonexistent"}) == \
        NameServer("10.0.0.6", 10043)
    (tmp_path / ".config" / "yarp").mkdir(parents=True)
    (tmp_path / ".config" / "yarp" / "yarp.conf").write_text("192.168.1.2 10000\n")
    assert find_server({"HOME": str(tmp_path)}) == NameServer("192.168.1.2", 10000)


def test_namespace_selects_its_own_conf_file(tmp_path: Path) -> None:
    (tmp_path / "_icub.conf").write_text("10.0.0.9 10009 yarp\n")
    (tmp_path / "yarp.conf").write_text("10.0.0.1 10000 yarp\n")
    env = {"YARP_CONFIG_HOME": str(tmp_path), "YARP_NAMESPACE": "/icub"}
    assert namespace(env) == "/icub"
    assert conf_path(env) == tmp_path / "_icub.conf"
    assert find_server(env) == NameServer("10.0.0.9", 10009)
    # without the variable, yarp_namespace.conf names it
    (tmp_path / "yarp_namespace.conf").write_text("/icub\n")
    assert find_server({"YARP_CONFIG_HOME": str(tmp_path)}) == NameServer("10.0.0.9", 10009)


def test_missing_conf_says_what_to_do(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="yarp conf HOST PORT.*--yarp-server"):
        find_server({"YARP_CONFIG_HOME": str(tmp_path)})


@pytest.mark.parametrize("text", ["garbage", "host:0", "host:99999", ":10000", "host:abc"])
def test_bad_server_strings(text: str) -> None:
    with pytest.raises(ConfigError, match="HOST:PORT"):
        parse_server(text)


def test_bad_conf_content_and_size(tmp_path: Path) -> None:
    (tmp_path / "yarp.conf").write_text("onlyhost\n")
    with pytest.raises(ConfigError, match="HOST PORT"):
        find_server({"YARP_CONFIG_HOME": str(tmp_path)})
    (tmp_path / "yarp.conf").write_text("127.0.0.1 10000 yarp " + "x" * 100_000)
    with pytest.raises(ConfigError, match="larger than"):
        find_server({"YARP_CONFIG_HOME": str(tmp_path)})
