"""``ferhal view``'s refusals in this process: usage errors exit 2 with one line, a server that cannot listen
exits 1, the missing extra is named with what to install, and a started view serves and stops."""

from __future__ import annotations

import signal
import sys
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from ferhal.errors import ConfigError
from ferhal.view import cli


@pytest.fixture(autouse=True)
def _keep_signal_handlers() -> Iterator[None]:
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


@pytest.mark.parametrize(("argv", "line"), [
    (["--port", "70000"], "ferhal view: --port 70000: must be 0..65535 (0 = any free port)"),
    (["--token", "  "], "ferhal view: --token is empty: give a secret, e.g. --token \"$(openssl rand -hex 16)\""),
    (["--max-fps", "2000"], "ferhal view: --max-fps 2000: must be 0..1000 (0 = no cap)"),
    (["--host", "0.0.0.0"], "ferhal view: --host 0.0.0.0: serving beyond loopback needs --token T (browsers then "
                            "open http://HOST:PORT/?token=T once) or --users FILE (the broker's users file)"),
])
def test_usage_errors_exit_2_with_one_line(argv: list[str], line: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["view", *argv]) == 2
    assert capsys.readouterr().err.strip() == line


def test_an_unreadable_users_file_is_a_usage_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "users"
    assert cli.main(["view", "--users", str(missing), "--port", "0"]) == 2
    assert capsys.readouterr().err.strip() == \
        f"ferhal view: users file {missing}: cannot read (No such file or directory)"


def test_without_the_view_extra_both_entries_say_what_to_install(monkeypatch: pytest.MonkeyPatch,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "aiohttp", None)
    assert cli.main(["view"]) == 2
    assert capsys.readouterr().err.strip() == "ferhal view: the web server is not installed: pip install 'ferhal[view]'"
    with pytest.raises(ConfigError, match=r"pip install 'ferhal\[view\]'"):
        cli.start_view("mqtt://127.0.0.1:1")


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_an_address_not_on_this_host_exits_1(broker, capsys: pytest.CaptureFixture[str]) -> None:
    # 192.0.2.1 (TEST-NET-1) is no address of this machine: the server cannot bind it
    assert cli.main(["view", "--broker", broker.url, "--host", "192.0.2.1", "--port", "0", "--token", "t0k"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("ferhal view: the view cannot serve on 192.0.2.1:0: ") and "\n" not in err, err


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_a_started_view_serves_its_page_and_stops(broker) -> None:
    view = cli.start_view(broker.url, port=0, token="s3cret")
    try:
        assert view.url == f"http://127.0.0.1:{view.port}/?token=s3cret"
        with urllib.request.urlopen(view.url, timeout=20) as r:  # noqa: S310 (loopback)
            assert r.status == 200 and b"<html" in r.read().lower()
    finally:
        view.stop()
        view.stop()  # a second stop is harmless
    assert not view._thread.is_alive()
