"""The ALLeds mock's service methods, its call log, restarts and CLI errors, run in the test thread.

libqi runs the hosted methods on its own threads (not traced by coverage); here the same methods are called
directly on the service object, and the mock's state and call log are checked as a test of a driver would.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import pytest
import qi

from ferhal.firmware_mocks import naoqi_leds
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock
from ferhal.firmware_mocks.naoqi_leds_model import ALLedsError

from .conftest import wait_until


def test_without_libqi_the_mock_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "qi", None)
    with pytest.raises(RuntimeError, match=r"^the Pepper mock needs libqi: pip install 'ferhal\[naoqi\]'"):
        NaoqiLedsMock()


def test_service_methods_change_the_leds_and_log_each_call() -> None:
    m = NaoqiLedsMock()  # not started: the fades answer at once (no completer)
    svc = m._service_class(m)
    assert svc.fadeRGB_rgb("FaceLeds", 0x0000FF, 0.0) is None
    assert svc.fadeRGB_name("ChestLeds", "yellow", 0.0) is None
    assert svc.fadeRGB_floats("LeftEarLeds", 0.0, 0.0, 0.5, 0.0) is None
    svc.fadeListRGB("RightFaceLeds", [0xFF0000, 0x00FF00], [0.0, 0.0])
    svc.fade("RightEarLeds", 0.0, 0.0)
    assert m.colour("LeftFaceLeds") == 0x0000FF
    assert m.colour("RightFaceLeds") == 0x00FF00
    assert m.colour("ChestLeds") == 0xFFFF00
    assert m.colour("LeftEarLeds") == 128
    assert m.colour("RightEarLeds") == 0
    svc.setIntensity("ChestLeds", 0.25)
    assert m.colour("ChestLeds") == 0x404040
    assert svc.getIntensity("EarLeds") == pytest.approx((0.5 * 10 + 0.0 * 10) / 20)
    svc.reset("AllLeds")
    assert m.colour("ChestLeds") == 0xFFFFFF
    assert m.colour("FaceLeds") == 0xFFFFFF and m.colour("EarLeds") == 0xFF
    assert {"FaceLeds", "LeftFaceLeds", "RightFaceLeds", "ChestLeds", "EarLeds", "AllLeds"} <= set(svc.listGroups())
    assert len(svc.listLEDs()) == 2 * 8 * 3 + 3 + 2 * 10
    assert [c.method for c in m.calls] == [
        "fadeRGB", "fadeRGB", "fadeRGB", "fadeListRGB", "fade", "setIntensity", "getIntensity", "reset",
        "listGroups", "listLEDs",
    ]
    assert m.calls[1].args == ("ChestLeds", "yellow", 0.0)
    assert m.calls[2].args == ("LeftEarLeds", 0.0, 0.0, 0.5, 0.0)
    assert m.calls[3].args == ("RightFaceLeds", [0xFF0000, 0x00FF00], [0.0, 0.0])
    assert all(c.error is None for c in m.calls)
    assert m.call_count == 10


@pytest.mark.parametrize(
    ("method", "args", "words"),
    [
        ("fadeRGB_rgb", ("NoseLeds", 0xFF0000, 0.1), "'NoseLeds' is neither a group nor an LED"),
        ("fadeRGB_name", ("FaceLeds", "pink", 0.1), "unknown colour name 'pink'"),
        ("fade", ("FaceLeds", 1.5, 0.1), "intensity 1.5 is out of range 0..1"),
        ("getIntensity", ("NoseLeds",), "ALLeds::getIntensity: 'NoseLeds' is neither"),
        ("fadeListRGB", ("FaceLeds", [0xFF0000], []), "they must be the same, non-zero length"),
    ],
)
def test_a_refused_call_raises_and_is_logged_with_its_error(method: str, args: tuple, words: str) -> None:
    m = NaoqiLedsMock()
    svc = m._service_class(m)
    before = m.colours("AllLeds")
    with pytest.raises(ALLedsError) as err:
        getattr(svc, method)(*args)
    assert words in str(err.value)
    assert m.call_count == 1 and m.calls[0].error == str(err.value)
    assert m.colours("AllLeds") == before


def test_a_started_mock_answers_a_fade_when_it_ends(mock: NaoqiLedsMock) -> None:
    svc = mock._service_class(mock)
    t0 = time.monotonic()
    fut = svc.fadeRGB_rgb("ChestLeds", 0xFF0000, 0.3)
    assert isinstance(fut, qi.Future)
    fut.wait(10_000)
    assert fut.isFinished() and not fut.hasError()
    assert time.monotonic() - t0 >= 0.29  # NAOqi's fades return when the fade has ended
    assert mock.colour("ChestLeds") == 0xFF0000


def test_call_log_since_and_clear(mock: NaoqiLedsMock) -> None:
    svc = mock._service_class(mock)
    svc.setIntensity("ChestLeds", 0.0)
    n = mock.call_count
    svc.reset("ChestLeds")
    svc.listLEDs()
    assert [c.method for c in mock.calls_since(n)] == ["reset", "listLEDs"]
    assert mock.wait_for_calls(n + 2, timeout=1.0)
    mock.clear_calls()
    assert mock.calls == [] and mock.call_count == 0
    assert not mock.wait_for_calls(1, timeout=0.05)
    svc.listGroups()
    assert [c.method for c in mock.calls] == ["listGroups"] and mock.call_count == 1


def test_restart_keeping_state_keeps_the_colours(mock: NaoqiLedsMock) -> None:
    url = mock.url
    mock._service_class(mock).fadeRGB_rgb("FaceLeds", 0x00FFFF, 0.0)
    assert mock.restart(keep_state=True) == url
    assert mock.colour("FaceLeds") == 0x00FFFF
    assert mock.restart() == url
    assert mock.colour("FaceLeds") == 0xFFFFFF


def test_completer_runs_the_next_callback_after_one_fails(caplog: pytest.LogCaptureFixture) -> None:
    comp = naoqi_leds._Completer()
    ran = threading.Event()

    def boom() -> None:
        raise ValueError("boom")

    try:
        now = time.monotonic()
        comp.at(now, boom)
        comp.at(now + 0.01, ran.set)
        assert ran.wait(10.0)
    finally:
        comp.close()
    assert "mock completion callback failed" in caplog.text


def test_completer_close_runs_what_is_pending() -> None:
    comp = naoqi_leds._Completer()
    ran = threading.Event()
    comp.at(time.monotonic() + 3600.0, ran.set)
    comp.close()
    assert ran.is_set()


def test_cli_port_out_of_range_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert naoqi_leds.main(["--port", "70000"]) == 2
    assert capsys.readouterr().err == "ferhal-mock pepper: --port 70000 is out of range 0..65535\n"


def test_cli_png_dir_that_cannot_be_made_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert naoqi_leds.main(["--png-dir", str(blocker / "sub"), "-q"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"ferhal-mock pepper: cannot create --png-dir {blocker / 'sub'}: ")
    assert err.count("\n") == 1


def test_png_is_drawn_after_set_intensity(tmp_path: Path) -> None:
    with NaoqiLedsMock(png_dir=tmp_path) as m:
        m._service_class(m).setIntensity("AllLeds", 0.0)
        assert wait_until(lambda: (tmp_path / "pepper.png").exists())
