"""A replayed session drives the iCub and Pepper mocks through the same faces as the live run did."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import ferhal
from ferhal import Expression
from ferhal.firmware_mocks.icub_face import IcubFaceMock
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock
from ferhal.protocol import ExpressionMessage, State, decode

DRIVE = str(Path(sys.executable).with_name("ferhal-drive"))
HAPPY_MOUTH, NEUTRAL_MOUTH = 0x0B, 0x08  # docs/HARDWARE.md: the iCub face board's mouth codes
GREEN, WHITE = 0x00FF00, 0xFFFFFF  # the Pepper palette's happy and neutral
SEQUENCE = [Expression.HAPPY, Expression.SAD, Expression.SURPRISE, Expression.ANGER, Expression.NEUTRAL]


def _changes(xs: list) -> list:
    out: list = []
    for x in xs:
        if not out or out[-1] != x:
            out.append(x)
    return out


def _mouths(icub: IcubFaceMock) -> list[int]:
    return _changes([int(c[1:], 16) for c in icub.commands if c.startswith("M")])


def _faces(pepper: NaoqiLedsMock, since: int) -> list[int]:
    return _changes([c.args[1] for c in pepper.calls_since(since) if c.method == "fadeRGB" and c.args[0] == "FaceLeds"])


def _poll(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.05)


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_replay_drives_the_mocks_like_the_live_run(broker, recorder, collector, run_ferhal, tmp_path: Path) -> None:
    icub = IcubFaceMock(link=tmp_path / "ttyICUB").start()
    pepper = NaoqiLedsMock()
    pepper.start()
    procs: list[subprocess.Popen[bytes]] = []
    statuses = collector(broker.url, "ferhal/status/#")
    try:
        for args in (["icub", "--port", str(tmp_path / "ttyICUB")], ["pepper", "--url", pepper.url, "--fade", "0.05"]):
            log = open(tmp_path / f"{args[0]}.log", "wb")
            procs.append(subprocess.Popen([DRIVE, *args, "--broker", broker.url, "--topic", "ferhal/expressions/esr9"],
                                          stdout=log, stderr=subprocess.STDOUT))
            log.close()

        def online(node: str) -> bool:
            got = [decode(d) for t, d, *_ in statuses.items() if t == f"ferhal/status/{node}"]
            return bool(got) and got[-1].state == State.ONLINE

        _poll(lambda: online("icub-driver") and online("pepper-driver"), 30, "both drivers online")
        time.sleep(1.0)  # whatever the drivers show at start is done
        out = tmp_path / "live.mcap"
        rec = recorder(out, broker.url, "--flush-interval", "0.2")
        icub.clear_log()
        p0 = len(pepper.calls)
        with ferhal.connect(broker.url) as bus:
            for i, e in enumerate(SEQUENCE):
                bus.publish("ferhal/expressions/esr9", ExpressionMessage(source="esr9", seq=i, category=e))
                time.sleep(1.0)
        _poll(lambda: _mouths(icub)[-1:] == [NEUTRAL_MOUTH] and _faces(pepper, p0)[-1:] == [WHITE], 20,
              "the live run to end on neutral")
        live_icub, live_pepper = _mouths(icub), _faces(pepper, p0)
        assert rec.stop() == 0, rec.stderr()
        assert live_icub[0] == HAPPY_MOUTH and live_icub[-1] == NEUTRAL_MOUTH and len(live_icub) >= 3, live_icub
        assert live_pepper[0] == GREEN and live_pepper[-1] == WHITE and len(live_pepper) == len(SEQUENCE), live_pepper

        icub.clear_log()
        p1 = len(pepper.calls)
        r = run_ferhal("replay", str(out), "--broker", broker.url, "--topics", "ferhal/expressions/#", "-q",
                       timeout=60)
        assert r.returncode == 0, r.stderr
        _poll(lambda: _mouths(icub) == live_icub and _faces(pepper, p1) == live_pepper, 20,
              f"the replay to show {live_icub} / {[hex(c) for c in live_pepper]} "
              f"(now {_mouths(icub)} / {[hex(c) for c in _faces(pepper, p1)]})")
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        pepper.stop()
        icub.close()
