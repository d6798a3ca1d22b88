"""``ferhal run``'s supervisor parts: the command lines it gives children, a broken driver entry point, the
readiness checks (a listener that is its own, a child that dies or stays unready), the output relay, a child
that ignores SIGTERM, and a node whose broker cannot be reached."""

from __future__ import annotations

import io
import logging
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ferhal.errors import ConfigError
from ferhal.topology import parse_topology
from ferhal.topology.runner import Child, NodeRunner, _relay, accepts, child_args, listens

TOPO = """broker = "mqtt://127.0.0.1:{port}"
[nodes.a]
[[nodes.a.broker]]
port = {port}
[[nodes.a.mock]]
device = "pepper"
port = 9559
png_dir = "/tmp/pepper-png"
[[nodes.a.mock]]
device = "pepper"
[[nodes.a.driver]]
driver = "icub"
topic = "ferhal/expressions/icub"
options = {{ port = "loop://" }}
[[nodes.a.manager]]
"""


def _runner(tmp_path: Path, port: int = 1883, **kw: object) -> NodeRunner:
    return NodeRunner(parse_topology(TOPO.format(port=port), str(tmp_path / "t.toml")), "a", **kw)  # type: ignore[arg-type]


def test_child_command_lines_for_a_pepper_mock_and_a_driver_on_its_own_topic(tmp_path: Path) -> None:
    r = _runner(tmp_path)
    pepper = r.node.of_kind("mock")[0]
    assert child_args(pepper, r.topology.broker, "a", quiet=True) == \
        ["pepper", "--port=9559", "--png-dir=/tmp/pepper-png", "-q"]
    driver = r.node.of_kind("driver")[0]
    args = child_args(driver, r.topology.broker, "a", quiet=False)
    assert args[:4] == ["--broker=mqtt://127.0.0.1:1883", "--node=a-driver1", "--wait",
                        "--topic=ferhal/expressions/icub"]
    assert args[-2:] == ["--", "icub"]


def test_an_in_process_part_has_no_command_line(tmp_path: Path) -> None:
    r = _runner(tmp_path)
    manager = r.node.of_kind("manager")[0]
    with pytest.raises(ConfigError) as exc:
        child_args(manager, r.topology.broker, "a", quiet=False)
    assert str(exc.value) == f"{manager.label}: manager does not run as a child process"


def test_a_driver_whose_entry_point_is_broken_is_a_config_error(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    import ferhal.drivers

    def broken(name: str) -> object:
        raise ImportError("No module named 'ferhal_icub_gone'")

    monkeypatch.setattr(ferhal.drivers, "load_plugin", broken)
    with pytest.raises(ConfigError) as exc:
        _runner(tmp_path)
    assert str(exc.value) == "a/driver#1: driver = 'icub' cannot be loaded: No module named 'ferhal_icub_gone'"


def test_accepts_and_listens_tell_our_listener_from_none(free_port) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert accepts("127.0.0.1", port) is True
        assert listens(os.getpid(), port) is True  # this process holds it
        other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
        try:
            assert listens(other.pid, port) is False  # a listener there, but not that process's
        finally:
            other.kill()
            other.wait(timeout=10)
        assert listens(other.pid, port) is False  # the process is gone: no /proc/PID/fd
    closed = free_port()
    assert accepts("127.0.0.1", closed) is False
    assert listens(os.getpid(), closed) is False


def _spawned(code: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)


def test_a_child_that_dies_or_never_listens_before_ready_is_named(tmp_path: Path, free_port) -> None:
    port = free_port()
    r = _runner(tmp_path, port=port, ready_timeout=0.5)
    broker = r.node.of_kind("broker")[0]
    dying = Child(broker, [], proc=_spawned("raise SystemExit(1)"))
    with pytest.raises(ConfigError) as exc:
        r._wait_ready(dying)
    assert str(exc.value) == "a/broker#1 exited with 1 before it was ready"
    idle = Child(broker, [], proc=_spawned("import time; time.sleep(30)"))
    try:
        t0 = time.monotonic()
        with pytest.raises(ConfigError) as exc:
            r._wait_ready(idle)
        assert str(exc.value) == "a/broker#1 was not ready within 0.5 s" and time.monotonic() - t0 < 15
    finally:
        idle.proc.kill()  # type: ignore[union-attr]
        idle.proc.wait(timeout=10)  # type: ignore[union-attr]
    # a Pepper mock on port 0 picks its own port: there is nothing to wait for
    any_port = r.node.of_kind("mock")[1]
    quick = Child(any_port, [], proc=_spawned("import time; time.sleep(30)"))
    try:
        r._wait_ready(quick)
        assert quick.proc.poll() is None  # type: ignore[union-attr]
    finally:
        quick.proc.kill()  # type: ignore[union-attr]
        quick.proc.wait(timeout=10)  # type: ignore[union-attr]


class _GoneStream:
    def __init__(self) -> None:
        self.writes = 0

    def write(self, text: str) -> int:
        self.writes += 1
        raise OSError(5, "Input/output error")

    def flush(self) -> None:
        pass


def test_the_relay_escapes_control_characters_and_drains_when_its_own_output_is_gone() -> None:
    out = io.StringIO()
    _relay(io.BytesIO(b"port 1883\x1b[2J\rready\n\xff\n"), out)
    assert out.getvalue() == "port 1883\\x1b[2J\\rready\n\\xff\n"
    src = io.BytesIO(b"one\ntwo\nthree\n")
    gone = _GoneStream()
    _relay(src, gone)
    assert gone.writes == 3 and src.closed  # every line was read, so the child never blocks on a full pipe


def test_a_child_that_ignores_sigterm_is_killed(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    r = _runner(tmp_path)
    proc = _spawned("import signal, time\nsignal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
                    "print('ready', flush=True)\ntime.sleep(60)")
    assert proc.stdout is not None and proc.stdout.readline() == b"ready\n"
    r.children.append(Child(r.node.of_kind("driver")[0], [], proc=proc))
    with caplog.at_level(logging.WARNING, logger="ferhal"):
        r._stop_children(("driver",))
    assert proc.returncode == -9
    assert "a/driver#1 did not stop on SIGTERM; killing it" in caplog.text
    proc.stdout.close()


def test_a_child_running_for_a_minute_has_its_backoff_reset(tmp_path: Path) -> None:
    r = _runner(tmp_path)
    proc = _spawned("import time; time.sleep(30)")
    try:
        child = Child(r.node.of_kind("driver")[0], [], proc=proc, started=time.monotonic() - 61, backoff=16.0)
        r.children.append(child)
        r.poll()
        assert child.backoff == 1.0 and child.restarts == 0 and not r.stop_event.is_set()
    finally:
        proc.kill()
        proc.wait(timeout=10)


def test_a_node_whose_broker_cannot_be_reached_stops_what_it_started_and_raises(tmp_path: Path, free_port) -> None:
    from ferhal.bus.client import BusError

    port = free_port()
    topo = parse_topology(f'broker = "mqtt://127.0.0.1:{port}"\n[nodes.a]\n[[nodes.a.manager]]\n',
                          str(tmp_path / "t.toml"))
    r = NodeRunner(topo, "a", ready_timeout=2)
    with pytest.raises(BusError) as exc:
        r.run(seconds=1)
    assert f"127.0.0.1:{port}" in str(exc.value)
    assert r.stop_event.is_set() and r.bus is None and r.children == []
