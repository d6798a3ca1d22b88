"""``ferhal-drive pepper`` end to end: expressions on the bus -> the node -> the ALLeds mock."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

import ferhal
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock
from ferhal.protocol import ExpressionMessage, StatusMessage, now_us

from .conftest import wait_until


def _drive(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "ferhal.drive", "pepper", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_node_shows_bus_expressions_on_the_mock(broker, mock: NaoqiLedsMock, closing) -> None:
    proc = _drive("--broker", broker.url, "--url", mock.url, "--fade", "0", "--groups", "FaceLeds", "-q")
    try:
        bus = closing(ferhal.connect(broker.url, node="pepper-test"))
        statuses: list[StatusMessage] = []
        bus.subscribe("ferhal/status/pepper-driver", lambda t, m: statuses.append(m))
        assert wait_until(lambda: any(s.state == 1 for s in statuses), timeout=20), proc.stderr
        for seq, name in enumerate(["sad", "anger"]):
            msg = ExpressionMessage(category=ferhal.Expression.from_name(name), source="test", seq=seq,
                                    stamp=now_us())
            bus.publish("ferhal/expressions/pepper", msg)
        assert wait_until(lambda: mock.colour("FaceLeds") == 0xFF0000)
        assert mock.colour("ChestLeds") == 0xFFFFFF  # --groups FaceLeds only
        mock.stop()
        assert wait_until(lambda: statuses[-1].state == 2)  # the node reports the fault
        mock.restart()
        assert wait_until(lambda: statuses[-1].state == 1 and mock.colour("FaceLeds") == 0xFF0000)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def test_node_with_unknown_group_exits_with_one_line(broker, mock: NaoqiLedsMock) -> None:
    proc = _drive("--broker", broker.url, "--url", mock.url, "--groups", "TailLeds")
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 2  # a configuration error (DECISIONS: exit 2, never restarted)
    assert "TailLeds" in err and err.strip().count("\n") == 0, err


@pytest.mark.parametrize(
    ("args", "rc", "says"),
    [
        (["--url", "tcp://127.0.0.1:{port}"], 1, "cannot connect to NAOqi at tcp://127.0.0.1:"),  # nobody there
        (["--fade", "0.5"], 2, "the following arguments are required: --url"),  # argparse
    ],
)
def test_node_cannot_start_without_a_robot(broker, dead_port, args: list[str], rc: int, says: str) -> None:
    proc = _drive("--broker", broker.url, *[a.format(port=dead_port()) for a in args])
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == rc and says in err, err


def test_a_missing_qi_is_one_line_naming_the_extra_and_exit_2(broker) -> None:
    code = ("import sys; sys.modules['qi'] = None; from ferhal.drive import main; "
            "sys.exit(main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "pepper", "--url", "tcp://127.0.0.1:9", "--broker",
                           broker.url, "--wait"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2  # not retried by --wait: installing the extra is what helps
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'ferhal[naoqi]'" in lines[0], proc.stderr
