"""``ferhal demo``'s parts in this process: its usage errors, how its monitor reads the mocks (face codes of
docs/HARDWARE.md §2, eye colours of §3), its verdict on a run that did not do its job, and its node keeper."""

from __future__ import annotations

import argparse
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from ferhal import demo
from ferhal.protocol import Expression, ExpressionMessage, State, StatusMessage, now_us

# ----------------------------------------------------------------------------- usage errors (exit 2)

@pytest.mark.parametrize(("argv", "text"), [
    (["--view-port", "70000"], "--view-port 70000: must be 0..65535 (0 = any free)"),
    (["--camera-size", "640"], "--camera-size '640': expected WIDTHxHEIGHT, e.g. 320x240"),
    (["--camera-size", "0x480"], "--camera-size '0x480': expected WIDTHxHEIGHT, e.g. 320x240"),
    (["--camera-size", "axb"], "--camera-size 'axb': expected WIDTHxHEIGHT, e.g. 320x240"),
    (["--hold", "0"], "--seconds, --fps and --hold must be positive"),
])
def test_bad_options_exit_2_with_one_line(argv: list[str], text: str, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert demo.main(["demo", *argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"ferhal demo: {text}"]
    assert not (tmp_path / "out").exists()  # refused before anything was written


# ----------------------------------------------------------------------------- the monitor

class FakeBus:
    def __init__(self) -> None:
        self.subs: dict[str, Any] = {}

    def subscribe(self, pattern: str, cb: Any, raw: bool = False) -> None:
        self.subs[pattern] = cb


@dataclass
class FaceState:
    left: int
    right: int
    mouth: int


class FakeIcub:
    """Shows a face as the board's state L/R/M; render fails when asked to (a picture is a nicety)."""

    def __init__(self) -> None:
        self.state = FaceState(2, 2, 8)
        self.broken_render = False

    def render(self) -> Any:
        import numpy as np

        if self.broken_render:
            raise RuntimeError("no display")
        return np.zeros((8, 8, 3), np.uint8)


@dataclass(frozen=True)
class Call:
    stamp: float
    method: str
    args: tuple[Any, ...]
    error: str | None = None


class FakePepper:
    def __init__(self) -> None:
        self.calls: list[Call] = []
        self.eyes: int | Exception = 0xFFFFFF

    def calls_since(self, n: int) -> list[Call]:
        return self.calls[n:]

    def colour(self, group: str) -> int:
        assert group == "FaceLeds"
        if isinstance(self.eyes, Exception):
            raise self.eyes
        return self.eyes

    def render(self) -> Any:
        import numpy as np

        return np.zeros((8, 8, 3), np.uint8)


def _monitor(tmp_path: Path) -> tuple[demo.Monitor, FakeBus, FakeIcub, FakePepper]:
    bus, icub, pepper = FakeBus(), FakeIcub(), FakePepper()
    out = tmp_path / "out"
    out.mkdir(mode=0o700)
    return demo.Monitor(bus, icub, pepper, out), bus, icub, pepper


def test_monitor_reads_the_face_codes_and_eye_colours_of_the_hardware_doc(tmp_path: Path) -> None:
    m, bus, icub, pepper = _monitor(tmp_path)
    assert set(bus.subs) == {"ferhal/expressions/+", "ferhal/status/#", "ferhal/frames/webcam"}
    icub.state = FaceState(0x02, 0x02, 0x0B)  # hap on L, R, M (docs/HARDWARE.md §2)
    pepper.eyes = 0x00FF00  # Happy: green
    m.poll()
    assert m.views["icub"].shown == Expression.HAPPY and m.views["pepper"].shown == Expression.HAPPY
    icub.state = FaceState(0x01, 0x09, 0xE9)  # Contempt: raw L01 R09 ME9
    pepper.eyes = 0xFF8000  # Surprise: orange
    m.poll()
    assert m.views["icub"].history == [Expression.HAPPY, Expression.CONTEMPT]
    assert m.views["pepper"].history == [Expression.HAPPY, Expression.SURPRISE]
    assert sorted(p.name for p in m.out.iterdir()) == [
        "icub-contempt.png", "icub-happy.png", "pepper-happy.png", "pepper-surprise.png"]


def test_monitor_goes_on_when_the_eyes_cannot_be_read_or_a_picture_fails(tmp_path: Path,
                                                                         caplog: pytest.LogCaptureFixture) -> None:
    m, bus, icub, pepper = _monitor(tmp_path)
    pepper.eyes = RuntimeError("unknown group FaceLeds")
    icub.state = FaceState(0x08, 0x08, 0x16)  # sur
    icub.broken_render = True
    m.poll()
    assert m.views["pepper"].shown is None and m.views["pepper"].history == []
    assert m.views["icub"].shown == Expression.SURPRISE  # noted even though its picture failed
    assert "no picture icub-surprise.png: no display" in caplog.text
    assert not (m.out / "icub-surprise.png").exists()


def test_monitor_counts_decisions_model_output_and_status_and_shows_them_in_its_table(tmp_path: Path) -> None:
    m, bus, icub, pepper = _monitor(tmp_path)
    on_expr, on_status = bus.subs["ferhal/expressions/+"], bus.subs["ferhal/status/#"]
    stamp = now_us() - 50_000
    on_expr("ferhal/expressions/fer1", ExpressionMessage(category=Expression.HAPPY, stamp=stamp,
                                                         raw=Expression.SAD))
    on_expr("ferhal/expressions/fer1", ExpressionMessage(category=Expression.NEUTRAL, stamp=stamp))
    on_expr("ferhal/expressions/fer1", StatusMessage(state=State.ONLINE))  # not an expression: ignored
    decision = ExpressionMessage(category=Expression.HAPPY, stamp=stamp)
    on_expr("ferhal/expressions/pepper", decision)
    on_status("ferhal/status/s-1-fer1", StatusMessage(state=State.FAULT, detail="model missing"))
    on_status("ferhal/status/pc-a", StatusMessage(state=State.ONLINE))
    on_status("ferhal/status/pc-b", b"not a status")  # ignored
    bus.subs["ferhal/frames/webcam"]("ferhal/frames/webcam", b"\x00")
    # the Pepper mock got fadeRGB(FaceLeds, green) 20 ms after the capture stamp; ChestLeds is not the eyes
    pepper.calls += [Call((stamp + 20_000) / 1e6, "fadeRGB", ("FaceLeds", 0x00FF00, 0.5)),
                     Call((stamp + 30_000) / 1e6, "fadeRGB", ("ChestLeds", 0x00FF00, 0.5)),
                     Call((stamp + 40_000) / 1e6, "fadeRGB", ("FaceLeds", 0x00FF00, 0.5), error="refused")]
    pepper.eyes = 0x00FF00
    m.poll()
    assert m.model_msgs == 2 and dict(m.raw_seen) == {"sad": 1, "neutral": 1}
    assert m.frames == 1
    assert m.status == {"s-1-fer1": "fault: model missing", "pc-a": "online"}
    pv = m.views["pepper"]
    assert pv.decisions == 1 and pv.last_decision == decision
    assert pv.latencies_ms == [pytest.approx(20.0, abs=0.01)]
    lines = m.table(3.25).splitlines()
    assert lines[0] == "ferhal demo    3.2 s"
    assert lines[2].split() == ["robot", "device", "shows", "decisions", "latency", "p50", "history"]
    assert lines[3].split() == ["icub", "Neutral", "0", "-", "Neutral"]
    assert lines[4].split() == ["pepper", "Happy", "1", "20", "ms", "Happy"]
    assert lines[-1] == "model: 2 expressions; fault: model missing"
    s = m.summary(3.25)
    assert s["robots"]["pepper"]["latency_ms"]["n"] == 1 and s["robots"]["pepper"]["shown"] == ["happy"]
    assert s["robots"]["icub"]["latency_ms"] == {"p50": None, "p99": None, "max": None, "n": 0, "all": []}


def test_icub_latency_is_measured_when_the_board_gets_the_decided_face(tmp_path: Path) -> None:
    m, bus, icub, pepper = _monitor(tmp_path)
    d = ExpressionMessage(category=Expression.SAD, stamp=now_us() - 10_000)
    bus.subs["ferhal/expressions/+"]("ferhal/expressions/icub", d)
    icub.state = FaceState(0x02, 0x02, 0x38)  # sad on L, R, M
    m.icub_changed(icub)
    m.icub_changed(icub)  # the same face again: no second measurement
    lat = m.views["icub"].latencies_ms
    assert len(lat) == 1 and 10.0 <= lat[0] < 10_000


# ----------------------------------------------------------------------------- the verdict

class FakeNode:
    def __init__(self, name: str, last: str) -> None:
        self.log = Path(f"/logs/{name}.log")
        self._last = last

    def last_lines(self, n: int = 5) -> str:
        return self._last


def _nodes(last: str = "") -> dict[str, Any]:
    return {n: FakeNode(n, last) for n in demo.NODES}


def test_verdict_names_the_first_part_that_did_not_do_its_job(tmp_path: Path) -> None:
    m, *_ = _monitor(tmp_path)
    logs = tmp_path
    assert demo._verdict(m, _nodes(), logs) == \
        "camera: no frames arrived on ferhal/frames/webcam; see /logs/pc-webcam.log"
    assert demo._verdict(m, _nodes("cannot open 7"), logs) == \
        "camera: no frames arrived on ferhal/frames/webcam; cannot open 7"
    m.frames = 12
    assert demo._verdict(m, _nodes("no face"), logs) == \
        "model: 12 frame(s) in, no expression out (no face found?); fer: no face; log: /logs/s-1.log"
    m.status["s-1-fer1"] = "online"
    assert "fer: online;" in str(demo._verdict(m, _nodes(), logs))
    m.model_msgs = 3
    assert demo._verdict(m, _nodes("port gone"), logs) == \
        "icub: the device showed nothing; driver: port gone; log: /logs/pc-icub.log"
    m.views["icub"].history.append(Expression.HAPPY)
    m.status["pc-pepper-driver1"] = "fault: NAOqi unreachable"
    assert demo._verdict(m, _nodes(), logs) == \
        "pepper: the device showed nothing; driver: fault: NAOqi unreachable; log: /logs/pc-pepper.log"
    m.views["pepper"].history.append(Expression.HAPPY)
    assert demo._verdict(m, _nodes(), logs) is None


# ----------------------------------------------------------------------------- the node keeper

def _node(tmp_path: Path, code: str) -> demo.NodeProcess:
    logs = tmp_path / "logs"
    logs.mkdir(mode=0o700, exist_ok=True)
    n = demo.NodeProcess("topo.toml", "pc-a", {"broker_port": "1883"}, False, logs)
    assert n.cmd[-6:] == ["run", "topo.toml", "--node", "pc-a", "--set", "broker_port=1883"]
    n.cmd = [sys.executable, "-c", code]
    return n


def _wait_exit(n: demo.NodeProcess) -> None:
    assert n.proc is not None
    n.proc.wait(timeout=30)


def test_a_node_with_a_configuration_error_stops_the_demo_and_is_named(tmp_path: Path) -> None:
    n = _node(tmp_path, "print('ferhal run: --set tty: no such device', flush=True); raise SystemExit(2)")
    try:
        n.start()
        _wait_exit(n)
        with pytest.raises(demo.DemoFailed) as exc:
            n.poll()
        assert str(exc.value) == (f"node pc-a stopped with a configuration error: ferhal run: --set tty: "
                                  f"no such device (log: {tmp_path / 'logs' / 'pc-a.log'})")
        assert exc.value.code == 1 and n.restarts == 0
    finally:
        n.stop()
        n.close()


def test_a_node_that_crashes_is_restarted(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    n = _node(tmp_path, "raise SystemExit(1)")
    try:
        n.start()
        _wait_exit(n)
        n.poll()
        assert n.restarts == 1 and "node pc-a exited with 1; restarting it" in caplog.text
        _wait_exit(n)
        n.poll()
        assert n.restarts == 2
    finally:
        n.stop()
        n.close()


def test_last_lines_of_a_missing_log_is_empty(tmp_path: Path) -> None:
    n = _node(tmp_path, "pass")
    try:
        n.log.unlink()
        assert n.last_lines() == ""
    finally:
        n.close()


# ----------------------------------------------------------------------------- the broker thread

def test_broker_thread_refuses_a_port_in_use_with_exit_2(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir(mode=0o700)
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        b = demo.BrokerThread(port, logs / "broker.log")
        with pytest.raises(demo.DemoFailed) as exc:
            b.start()
        b.stop()  # after a failed start: only the log handler to close
    assert exc.value.code == 2
    assert str(exc.value) == (f"broker: --port {port}: 127.0.0.1:{port} is already in use; "
                              f"choose another port, or 0 for any free one")


# ----------------------------------------------------------------------------- --record

class _StoppableBroker:
    def __init__(self) -> None:
        self.stopped = 0

    def stop(self) -> None:
        self.stopped += 1


def test_record_off_starts_nothing(tmp_path: Path) -> None:
    b = _StoppableBroker()
    assert demo._start_recording(argparse.Namespace(record=False), 1, tmp_path, b) is None
    assert b.stopped == 0


def test_record_without_a_broker_to_record_fails_and_stops_the_demo_broker(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: nothing accepts there
        b = _StoppableBroker()
        with pytest.raises(demo.DemoFailed) as exc:
            demo._start_recording(argparse.Namespace(record=True), port, tmp_path, b)
    assert str(exc.value).startswith(f"--record: cannot reach the broker at mqtt://127.0.0.1:{port}")
    assert exc.value.code == 1 and b.stopped == 1


def test_record_without_the_record_extra_says_what_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    class NoMcap:  # as if the package were not installed
        @staticmethod
        def find_spec(fullname: str, *args: object) -> None:
            if fullname == "mcap":
                raise ModuleNotFoundError("No module named 'mcap'", name="mcap")

    for name in [m for m in sys.modules if m.startswith(("ferhal.record", "mcap"))]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(sys, "meta_path", [NoMcap, *sys.meta_path])
    b = _StoppableBroker()
    with pytest.raises(demo.DemoFailed) as exc:
        demo._start_recording(argparse.Namespace(record=True), 1, tmp_path, b)
    assert str(exc.value) == "--record needs the record extra (mcap is missing): pip install 'ferhal[record]'"
    assert exc.value.code == 2 and b.stopped == 1
