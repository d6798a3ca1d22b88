"""The Pepper driver against the ALLeds mock over real libqi sessions on loopback."""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import Counter

import pytest

import ferhal
from ferhal import ConfigError, DriverError, Expression
from ferhal.drivers import DriverPlugin, load_plugin
from ferhal.drivers.pepper_leds import PepperLedsPlugin
from ferhal.drivers.pepper_leds.client import FAULT, OFFLINE, ONLINE, import_qi, normalise_url
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock

from .conftest import wait_until

# docs/HARDWARE.md §3, the reference interface's palette, typed from the table (not the palette under test)
HARDWARE_COLOURS = {"neutral": 0xFFFFFF, "happy": 0x00FF00, "sad": 0x0000FF, "surprise": 0xFF8000,
                    "fear": 0xFFFF00, "disgust": 0xFF00FF, "anger": 0xFF0000, "contempt": 0x00FFFF}


def fade_calls(mock: NaoqiLedsMock, since: int = 0) -> list[tuple]:
    return [c.args for c in mock.calls_since(since) if c.method == "fadeRGB"]


def test_plugin_is_registered() -> None:
    plugin = load_plugin("pepper")
    assert plugin is PepperLedsPlugin and issubclass(plugin, DriverPlugin)
    assert plugin.default_topic == "ferhal/expressions/pepper"


@pytest.mark.parametrize("expression", list(Expression))
def test_each_category_reaches_its_colour(mock: NaoqiLedsMock, open_pepper, expression: Expression) -> None:
    colour = HARDWARE_COLOURS[expression.name.lower()]
    d = open_pepper(url=mock.url, fade=0.1)
    base = mock.call_count
    if colour == 0xFFFFFF:  # the LEDs start white: go elsewhere first so the change is visible
        d.show(Expression.ANGER)
        assert mock.wait_for_calls(base + 2, timeout=10)
        base = mock.call_count
    d.show(expression)
    assert mock.wait_for_calls(base + 2, timeout=10)
    got = Counter(a[:2] for a in fade_calls(mock, base))
    assert got == Counter([("FaceLeds", colour), ("ChestLeds", colour)])
    assert all(abs(a[2] - 0.1) < 1e-6 for a in fade_calls(mock, base))
    assert wait_until(lambda: mock.colour("FaceLeds") == colour and mock.colour("ChestLeds") == colour)
    assert mock.colour("EarLeds") == 0xFF  # not a default group: untouched
    assert d.status[0] == ONLINE


def test_unchanged_colour_makes_no_call(mock: NaoqiLedsMock, open_pepper) -> None:
    d = open_pepper(url=mock.url, palette={"fear": 0x00FF00})  # fear shares happy's green
    base = mock.call_count
    d.show("happy")
    d.show(Expression.HAPPY)
    d.show("fear")
    d.show(2)  # sad: a change
    assert mock.wait_for_calls(base + 4, timeout=10)
    d.show(2)
    d.show("neutral")  # the last change; once its calls are in, the log is complete
    assert mock.wait_for_calls(base + 6, timeout=10)
    got = Counter((a[0], a[1]) for a in fade_calls(mock, base))
    assert got == Counter({("FaceLeds", 0x00FF00): 1, ("ChestLeds", 0x00FF00): 1,
                           ("FaceLeds", 0x0000FF): 1, ("ChestLeds", 0x0000FF): 1,
                           ("FaceLeds", 0xFFFFFF): 1, ("ChestLeds", 0xFFFFFF): 1})
    assert mock.call_count == base + 6


def test_show_does_not_wait_for_the_fade(mock: NaoqiLedsMock, open_pepper) -> None:
    d = open_pepper(url=mock.url, fade=60.0)
    base = mock.call_count
    d.show("sad")
    returned = time.monotonic()
    assert mock.wait_for_calls(base + 2, timeout=10)
    assert returned < mock.settles_at("FaceLeds")  # show() came back while the 60 s fade runs
    d.close()  # nor does close() wait for it
    assert d.status[0] == OFFLINE


def test_intensity_scales_the_colour(mock: NaoqiLedsMock, open_pepper) -> None:
    d = open_pepper(url=mock.url, intensity=0.5, fade=0.0)
    d.show("surprise")  # 0xFF8000 at half
    assert wait_until(lambda: mock.colour("FaceLeds") == 0x804000 and mock.colour("ChestLeds") == 0x804000)


def test_custom_groups_and_palette_file(mock: NaoqiLedsMock, open_pepper, tmp_path) -> None:
    f = tmp_path / "palette.toml"
    f.write_text('[palette]\nhappy = "#102030"\n')
    d = open_pepper(url=mock.url, groups=["LeftFaceLeds"], palette=str(f), fade=0.0)
    d.show("happy")
    assert wait_until(lambda: mock.colour("LeftFaceLeds") == 0x102030)
    assert mock.colour("RightFaceLeds") == 0xFFFFFF
    assert mock.colour("ChestLeds") == 0xFFFFFF


def test_robot_going_away_and_back_is_survived(mock: NaoqiLedsMock, open_pepper) -> None:
    d = open_pepper(url=mock.url, fade=0.05)
    d.show("happy")
    assert wait_until(lambda: mock.colour("FaceLeds") == 0x00FF00)
    mock.stop()
    assert wait_until(lambda: d.status[0] == FAULT)
    assert mock.url in d.status[1]
    d.show("anger")  # while away: remembered, not raised
    mock.restart()  # the same port; the LEDs come back white, as after a reboot
    assert wait_until(lambda: d.status[0] == ONLINE)
    assert wait_until(lambda: mock.colour("FaceLeds") == 0xFF0000 and mock.colour("ChestLeds") == 0xFF0000)
    assert d.stats["reconnects"] == 1
    base = mock.call_count
    d.show("sad")  # and it keeps working
    assert wait_until(lambda: mock.colour("FaceLeds") == mock.colour("ChestLeds") == 0x0000FF)
    assert mock.wait_for_calls(base + 2, timeout=10) and mock.call_count == base + 2


def test_restart_restores_the_colour_it_shows(mock: NaoqiLedsMock, open_pepper) -> None:
    d = open_pepper(url=mock.url, fade=0.0)
    d.show("contempt")
    assert wait_until(lambda: mock.colour("ChestLeds") == 0x00FFFF)
    for _ in range(2):
        mock.restart()  # reset to white
        assert wait_until(lambda: mock.colour("FaceLeds") == mock.colour("ChestLeds") == 0x00FFFF)


def test_concurrent_shows_end_on_the_last(mock: NaoqiLedsMock, open_pepper) -> None:
    d = open_pepper(url=mock.url, fade=0.0)
    order = [e for e in Expression if e != Expression.CONTEMPT]

    def hammer(k: int) -> None:
        for i in range(40):
            d.show(order[(i + k) % len(order)])

    threads = [threading.Thread(target=hammer, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    d.show(Expression.CONTEMPT)
    assert wait_until(lambda: mock.colour("FaceLeds") == 0x00FFFF and mock.colour("ChestLeds") == 0x00FFFF)
    assert d.stats["call_errors"] == 0


def test_unknown_group_is_a_clear_error(mock: NaoqiLedsMock) -> None:
    with pytest.raises(ConfigError, match="'TailLeds'") as info:
        ferhal.open_driver("pepper", url=mock.url, groups=["FaceLeds", "TailLeds"])
    assert "listGroups" in str(info.value) and "ChestLeds" in str(info.value)


def test_unreachable_url_is_a_clear_error(dead_port) -> None:
    url = f"tcp://127.0.0.1:{dead_port()}"
    with pytest.raises(DriverError, match="cannot connect to NAOqi at " + url):
        ferhal.open_driver("pepper", url=url, timeout=3.0)


@pytest.mark.parametrize("url", ["http://127.0.0.1:9559", "", "tcp://:9559", "tcp://host:99999", None])
def test_bad_url_is_a_config_error(url) -> None:
    with pytest.raises(ConfigError, match="url"):
        ferhal.open_driver("pepper", url=url)


def test_url_defaults() -> None:
    assert normalise_url("192.0.2.7") == "tcp://192.0.2.7:9559"
    assert normalise_url("tcp://pepper.local") == "tcp://pepper.local:9559"
    assert normalise_url("tcp://127.0.0.1:1234") == "tcp://127.0.0.1:1234"


def test_bad_palette_and_options_fail_the_open(mock: NaoqiLedsMock, tmp_path) -> None:
    f = tmp_path / "p.toml"
    f.write_text("[palette]\nhappy = 0x1000000\n")
    with pytest.raises(ConfigError, match="out of range"):
        ferhal.open_driver("pepper", url=mock.url, palette=f)
    with pytest.raises(ConfigError, match="unknown category"):
        ferhal.open_driver("pepper", url=mock.url, palette={"joy": 0x00FF00})
    with pytest.raises(ConfigError, match="intensity"):
        ferhal.open_driver("pepper", url=mock.url, intensity=2)
    with pytest.raises(ConfigError, match="colour"):
        ferhal.open_driver("pepper", url=mock.url, colour="red")
    with pytest.raises(ConfigError, match="backoff"):
        ferhal.open_driver("pepper", url=mock.url, backoff=(1.0, 0.5))
    with pytest.raises(ConfigError, match="timeout"):
        ferhal.open_driver("pepper", url=mock.url, timeout=0)


def test_context_manager_and_closed_driver(mock: NaoqiLedsMock) -> None:
    with ferhal.open_driver("pepper", url=mock.url, fade=0.0) as d:
        d.show("fear")
        assert wait_until(lambda: mock.colour("FaceLeds") == 0xFFFF00)
    assert d.status == (OFFLINE, "closed")
    with pytest.raises(DriverError, match="closed"):
        d.show("happy")
    d.close()  # idempotent


def test_cli_options(mock: NaoqiLedsMock, tmp_path) -> None:
    f = tmp_path / "p.toml"
    f.write_text("[palette]\nsad = 0x000080\n")
    parser = argparse.ArgumentParser()
    PepperLedsPlugin.add_arguments(parser)
    with pytest.raises(SystemExit):
        parser.parse_args([])  # --url is required
    args = parser.parse_args(["--url", mock.url, "--groups", "ChestLeds", "--palette", str(f),
                              "--fade", "0", "--intensity", "0.5"])
    d = PepperLedsPlugin.open_from_args(args)
    try:
        d.show("sad")
        assert wait_until(lambda: mock.colour("ChestLeds") == 0x000040)
        assert mock.colour("FaceLeds") == 0xFFFFFF
    finally:
        d.close()


def test_missing_qi_names_the_extra(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "qi", None)  # import qi now raises ImportError
    with pytest.raises(DriverError, match=r"ferhal\[naoqi\]"):
        import_qi()
