"""The plugin options API: each driver declares its options as data; ferhal-drive and ferhal run use them."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from ferhal import ConfigError
from ferhal.drivers import DriverPlugin, Option, load_plugin
from ferhal.drivers.options import check_serial_port


def drive(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "ferhal.drive", *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize(
    ("name", "options"),
    [("icub", ["port", "emotions", "mapping", "baud", "eyelids", "refresh"]),
     ("pepper", ["url", "groups", "palette", "fade", "intensity"])],
)
def test_each_plugin_declares_its_options(name: str, options: list[str]) -> None:
    plugin = load_plugin(name)
    assert [o.name for o in plugin.options] == options
    assert all(isinstance(o, Option) and o.help for o in plugin.options)


def test_declared_values_checked() -> None:
    icub = load_plugin("icub")
    assert icub.check_options({"port": "loop://", "baud": "19200"}) == {
        "port": "loop://", "baud": 19200, "emotions": None, "mapping": None, "eyelids": True, "refresh": None}
    pepper = load_plugin("pepper")
    assert pepper.check_options({"url": "tcp://p:9559", "groups": "FaceLeds", "fade": 1})["groups"] == ["FaceLeds"]
    with pytest.raises(ConfigError, match=r"options.fade = -1: must be a finite number >= 0"):
        pepper.check_options({"url": "tcp://p:9559", "fade": -1})
    with pytest.raises(ConfigError, match=r"options.wait: 'wait' is set by ferhal run"):
        icub.check_options({"port": "loop://", "wait": True})


def test_reserved_names_cannot_be_declared() -> None:
    for bad in ("broker", "node", "topic", "allow_port_scheme", "Port", "-x"):
        with pytest.raises(ValueError):
            Option(bad, "str", help="x")


def test_option_args_join_values_to_flags() -> None:
    icub = load_plugin("icub")
    args = icub.option_args({"port": "--node=evil", "eyelids": False, "refresh": 0.5})
    assert args == ["--port=--node=evil", "--no-eyelids", "--refresh=0.5"]
    # and ferhal-drive's parser, built from the same declarations, reads them back as the values they are
    parser = argparse.ArgumentParser()
    parser.add_argument("--node", default="icub-driver")
    icub.add_arguments(parser)
    ns = parser.parse_args(args)
    assert ns.port == "--node=evil" and ns.node == "icub-driver"
    assert ns.eyelids is False and ns.refresh == 0.5 and ns.baud == 9600
    pepper = load_plugin("pepper")
    p2 = argparse.ArgumentParser()
    pepper.add_arguments(p2)
    ns = p2.parse_args(pepper.option_args({"url": "tcp://x:1", "groups": ["A", "B"]}))
    assert ns.groups == ["A", "B"] and ns.intensity == 1.0


@pytest.mark.parametrize(
    ("port", "allowed", "ok"),
    [("/dev/ttyACM0", (), True), ("COM3", (), True), ("socket://h:1", (), True), ("RFC2217://h:1", (), True),
     ("loop://", (), True), ("spy://loop://?file=/tmp/x", (), False), ("spy://loop://", ("spy",), True),
     ("hwgrep://.*", ("spy",), False), ("alt://x", (), False), ("", (), False)],
)
def test_serial_port_allow_list(port: str, allowed: tuple[str, ...], ok: bool) -> None:
    if ok:
        assert check_serial_port(port, allowed) == port
    else:
        with pytest.raises(ConfigError):
            check_serial_port(port, allowed)


def test_ferhal_drive_help_comes_from_the_declarations() -> None:
    r = drive("icub", "--help")
    assert r.returncode == 0
    for o in load_plugin("icub").options:
        assert o.flag in r.stdout
    assert "--allow-port-scheme" in r.stdout and "(default 9600)" in r.stdout
    assert "--allow-port-scheme" not in drive("pepper", "--help").stdout  # pepper has no serial port


def test_ferhal_drive_range_errors_are_usage_errors() -> None:
    r = drive("icub", "--port", "loop://", "--baud", "0")
    assert r.returncode == 2 and "--baud" in r.stderr and ">= 50" in r.stderr
    r = drive("pepper", "--url", "tcp://x:1", "--intensity", "nan")
    assert r.returncode == 2 and "--intensity" in r.stderr


def test_ferhal_drive_refuses_port_schemes_unless_allowed(tmp_path) -> None:
    target = tmp_path / "victim"
    target.write_text("keep me")
    r = drive("icub", "--port", f"spy://loop://?file={target}", "--broker", "mqtt://127.0.0.1:1")
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        f"ferhal-drive: --port = 'spy://loop://?file={target}': pyserial URL scheme spy:// is not allowed (only "
        "device paths and socket://, rfc2217://, loop://); pass --allow-port-scheme spy if you mean it"]
    assert target.read_text() == "keep me"
    # allowed by name, the check passes (and the run then fails on the unreachable broker, exit 1)
    r = drive("icub", "--port", "hwgrep://nothing-matches", "--allow-port-scheme", "hwgrep",
              "--broker", "mqtt://127.0.0.1:1")
    assert r.returncode == 1 and "scheme" not in r.stderr


def test_python_api_checks_the_scheme_too() -> None:
    import ferhal

    with pytest.raises(ConfigError, match="spy://"):
        ferhal.open_driver("icub", port="spy://loop://")


def test_a_plugin_without_declarations_still_works() -> None:
    class Bare(DriverPlugin):
        name = "bare"
        default_topic = "x"

        @classmethod
        def open(cls, **kwargs):  # type: ignore[no-untyped-def]
            raise NotImplementedError

    assert Bare.check_options({}) == {}
    with pytest.raises(ConfigError, match="has no option 'port'"):
        Bare.check_options({"port": "x"})
