"""What every bus tool shares (ferhal.bus.cli): argument types that make usage errors, the broker hint, and
``--wait`` waiting (saying so once) until the broker answers or the tool is stopped."""

from __future__ import annotations

import argparse
import logging
import threading
import time

import pytest

from ferhal.bus import cli
from ferhal.bus.client import BusError
from ferhal.errors import ConfigError


@pytest.mark.parametrize(("text", "value"), [("1", 1), ("0x10", 16), ("250", 250)])
def test_positive_int_reads_decimal_and_hex(text: str, value: int) -> None:
    assert cli.positive_int(text) == value


@pytest.mark.parametrize(("text", "message"), [("ten", "'ten' is not an integer"), ("0", "'0' must be at least 1"),
                                               ("-3", "'-3' must be at least 1")])
def test_positive_int_refuses(text: str, message: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError) as exc:
        cli.positive_int(text)
    assert str(exc.value) == message


@pytest.mark.parametrize(("text", "message"), [("soon", "'soon' is not a number"),
                                               ("-1", "'-1' must be a finite number >= 0"),
                                               ("inf", "'inf' must be a finite number >= 0"),
                                               ("nan", "'nan' must be a finite number >= 0")])
def test_non_negative_float_refuses(text: str, message: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError) as exc:
        cli.non_negative_float(text)
    assert str(exc.value) == message
    assert cli.non_negative_float("0") == 0.0 and cli.non_negative_float("2.5") == 2.5


def test_a_heartbeat_flag_that_is_negative_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    p = argparse.ArgumentParser(prog="t")
    cli.add_heartbeat_argument(p)
    assert p.parse_args(["--heartbeat", "0"]).heartbeat == 0.0
    with pytest.raises(SystemExit) as exc:
        p.parse_args(["--heartbeat", "-2"])
    assert exc.value.code == 2 and "'-2' must be a finite number >= 0" in capsys.readouterr().err


def test_broker_error_adds_the_hint_only_when_no_broker_answered() -> None:
    assert cli.broker_error("cannot reach broker 127.0.0.1:1: refused") == \
        f"cannot reach broker 127.0.0.1:1: refused; {cli.BROKER_HINT}"
    assert cli.broker_error("not authorised: bad password") == "not authorised: bad password"


def test_without_wait_an_unreachable_broker_fails_at_once(free_port) -> None:
    with pytest.raises(BusError):
        cli.connect_bus(f"mqtt://127.0.0.1:{free_port()}", "t", wait=False, stop=threading.Event(),
                        log=logging.getLogger("t"))


def test_a_bad_url_is_a_config_error_even_with_wait() -> None:
    with pytest.raises(ConfigError):
        cli.connect_bus("ftp://127.0.0.1", "t", wait=True, stop=threading.Event(), log=logging.getLogger("t"))


def test_wait_retries_says_so_once_and_returns_none_when_stopped(free_port,
                                                                  caplog: pytest.LogCaptureFixture) -> None:
    stop = threading.Event()
    timer = threading.Timer(1.0, stop.set)
    timer.start()
    t0 = time.monotonic()
    try:
        with caplog.at_level(logging.WARNING, logger="t"):
            got = cli.connect_bus(f"mqtt://127.0.0.1:{free_port()}", "t", wait=True, stop=stop,
                                  log=logging.getLogger("t"), retry=0.1)
    finally:
        timer.cancel()
    assert got is None and time.monotonic() - t0 < 20
    waits = [r for r in caplog.records if "waiting for it (--wait), retrying every 0.1 s" in r.getMessage()]
    assert len(waits) == 1


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_wait_returns_the_client_once_the_broker_answers(broker) -> None:
    bus = cli.connect_bus(broker.url, "t", wait=True, stop=threading.Event(), log=logging.getLogger("t"), retry=0.1)
    try:
        assert bus is not None and bus.connected
    finally:
        bus.close()
