"""The supervisor of ``ferhal run``: exit 2 is fatal and reported once, exit 1 is restarted; stop order; signals.

Real processes throughout: ``ferhal run`` and ``ferhal-broker`` as subprocesses, a foreign listener
holding a port, the iCub face-board mock on a real pty.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ferhal.topology import parse_topology
from ferhal.topology.runner import Child, NodeRunner, listens


def ferhal_run(toml: Path, *extra: str, log: Path) -> subprocess.Popen[bytes]:
    with open(log, "wb") as out:
        return subprocess.Popen([sys.executable, "-m", "ferhal.cli", "run", str(toml), "--node", "a", *extra],
                                stdout=out, stderr=subprocess.STDOUT, cwd=toml.parent)


def finish(proc: subprocess.Popen[bytes], timeout: float = 60) -> int:
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
        pytest.fail(f"process did not end within {timeout:g} s")


#: how many ports a test tries before it gives up: the port is picked free, released, then bound by the
#: topology's broker, so another program may take it in between (the broker then exits 2, "already in use")
PORT_ATTEMPTS = 3


def port_taken(log: Path) -> bool:
    """True if the topology's broker could not bind its port (another program took it after it was picked)."""
    return "address already in use" in log.read_bytes().decode("utf-8", "replace")


def run_on_a_free_port(tmp_path: Path, free_port, topology: str, *extra: str, wait_for=None, ready: str = "",
                       timeout: float = 30) -> tuple[subprocess.Popen[bytes], int, Path]:
    """``ferhal run`` of ``topology`` (``{port}`` in it replaced), retried on a new port while the broker
    reports its port taken, at most PORT_ATTEMPTS times; with ``ready``, also waits for that text in the log."""
    for attempt in range(PORT_ATTEMPTS):
        port = free_port()
        toml = tmp_path / f"t{attempt}.toml"
        toml.write_text(topology.replace("{port}", str(port)), encoding="utf-8")
        log = tmp_path / f"run{attempt}.log"
        proc = ferhal_run(toml, *extra, log=log)
        if not ready:
            if finish(proc) == 2 and port_taken(log):
                continue
            return proc, port, log
        try:
            wait_for(lambda: ready in log.read_bytes().decode("utf-8", "replace") or port_taken(log)  # noqa: B023
                     or proc.poll() is not None, timeout, f"'{ready}' in the log")  # noqa: B023
        except BaseException:
            proc.kill()
            proc.wait(timeout=10)
            raise
        if port_taken(log) and ready not in log.read_bytes().decode("utf-8", "replace"):
            proc.send_signal(signal.SIGTERM)
            finish(proc)
            continue
        return proc, port, log
    pytest.fail(f"the topology's broker found its port taken {PORT_ATTEMPTS} times")


@pytest.fixture
def foreign() -> socket.socket:
    """Another program listening on a loopback port (it never answers)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(8)
    s.setblocking(False)
    yield s
    s.close()


def test_port_taken_ends_ferhal_run_with_one_line_and_exit_2(tmp_path: Path, foreign: socket.socket) -> None:
    port = foreign.getsockname()[1]
    toml = tmp_path / "t.toml"
    toml.write_text(f'broker = "mqtt://127.0.0.1:{port}"\n[nodes.a]\n[[nodes.a.broker]]\nport = {port}\n'
                    '[[nodes.a.manager]]\n')
    log = tmp_path / "run.log"
    rc = finish(ferhal_run(toml, log=log))
    text = log.read_text()
    assert rc == 2, text
    broker_lines = [x for x in text.splitlines() if x.startswith("ferhal-broker:")]
    assert len(broker_lines) == 1, text  # one attempt, never restarted
    assert f"127.0.0.1:{port}" in broker_lines[0] and "already in use" in broker_lines[0]
    run_lines = [x for x in text.splitlines() if x.startswith("ferhal run:")]
    assert len(run_lines) == 1 and "a/broker#1" in run_lines[0] and "exited with 2" in run_lines[0], text
    assert "not restarted" in run_lines[0] and "Traceback" not in text and "restarting" not in text
    # and nothing attached itself to the foreign listener
    with pytest.raises(BlockingIOError):
        foreign.accept()


def test_broker_retries_a_taken_port_then_binds(tmp_path: Path, wait_for) -> None:
    holder = socket.socket()
    holder.bind(("127.0.0.1", 0))
    holder.listen(1)
    port = holder.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "ferhal.broker.cli", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        time.sleep(1.0)  # the broker is retrying now (it gives up only after 5 s)
        assert proc.poll() is None
        holder.close()  # the old owner lets go, as a crashed broker's socket does
        wait_for(lambda: listens(proc.pid, port), 10, "the broker to bind once the port is free")
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        holder.close()


def test_broker_gives_up_after_retrying_with_exit_2(foreign: socket.socket) -> None:
    port = foreign.getsockname()[1]
    r = subprocess.run([sys.executable, "-m", "ferhal.broker.cli", "--port", str(port)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"ferhal-broker: cannot listen on 127.0.0.1:{port}: address already in use (tried for 5 s); another "
        f"broker or program holds the port: stop it, or choose another port with --port"]


def _runner(tmp_path: Path) -> NodeRunner:
    topo = parse_topology('[nodes.a]\n[[nodes.a.camera]]\nname = "c"\nsource = "0"\n', str(tmp_path / "t.toml"))
    return NodeRunner(topo, "a")


def _exited(code: int) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen([sys.executable, "-c", f"raise SystemExit({code})"])
    proc.wait(timeout=30)
    return proc


def test_exit_2_is_fatal_and_not_restarted(tmp_path: Path) -> None:
    runner = _runner(tmp_path)
    comp = runner.node.of_kind("camera")[0]
    child = Child(comp, [], proc=_exited(2), started=time.monotonic())
    runner.children.append(child)
    runner.poll()
    assert runner.stop_event.is_set() and child.restarts == 0 and child.exit_codes == [2]
    assert runner.fatal.startswith("a/camera#1 (ferhal-cam) exited with 2, a usage or configuration error")
    runner.poll()  # polled again (it is not, after stop_event), it still reports nothing new
    assert child.restarts == 0


def test_exit_1_is_restarted_with_backoff(tmp_path: Path) -> None:
    runner = _runner(tmp_path)
    comp = runner.node.of_kind("camera")[0]
    child = Child(comp, [], proc=_exited(1), started=time.monotonic())
    runner.children.append(child)
    before = time.monotonic()
    runner.poll()
    assert not runner.stop_event.is_set() and runner.fatal == ""
    assert child.proc is None and child.restarts == 1 and child.next_start >= before + 1.0 and child.backoff == 2.0


def test_clean_stop_order_and_ctrl_c(tmp_path: Path, wait_for, free_port) -> None:
    link = tmp_path / "tty"
    proc, _port, log = run_on_a_free_port(
        tmp_path, free_port,
        'broker = "mqtt://127.0.0.1:{port}"\n[nodes.a]\n'
        "[[nodes.a.broker]]\nport = {port}\n"
        f'[[nodes.a.mock]]\ndevice = "icub-face"\nlink = "{link}"\n'
        '[[nodes.a.manager]]\noutputs = ["ferhal/expressions/icub"]\n'
        f'[[nodes.a.driver]]\ndriver = "icub"\noptions = {{ port = "{link}" }}\n',
        wait_for=wait_for, ready="showing expressions")
    if proc.poll() is not None:
        pytest.fail(f"ferhal run ended with {proc.returncode} before the driver ran:\n{log.read_text()}")
    proc.send_signal(signal.SIGINT)  # what Ctrl-C sends
    rc = finish(proc)
    text = log.read_text()
    assert rc == 0, text
    assert "got SIGINT" in text and "SIGTERM" not in text, text
    assert "lost" not in text and "Traceback" not in text and "KeyboardInterrupt" not in text, text
    lines = text.splitlines()

    def where(needle: str) -> int:
        return next(i for i, x in enumerate(lines) if needle in x)

    # drivers before mocks before the broker
    assert where("ferhal.drive INFO: stopped:") < where("stopped after") < where("ferhal.broker INFO stopping"), text


def test_run_stops_the_node_and_returns_2_when_a_child_exits_2(tmp_path: Path) -> None:
    runner = _runner(tmp_path)
    comp = runner.node.of_kind("camera")[0]
    fine = Child(comp, [], proc=subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"]),
                 started=time.monotonic())
    bad = Child(comp, [], proc=_exited(2), started=time.monotonic())
    runner.start = lambda: runner.children.extend([fine, bad])  # type: ignore[method-assign]
    assert runner.run(seconds=30) == 2
    assert "exited with 2" in runner.fatal and bad.restarts == 0
    assert fine.proc is not None and fine.proc.returncode == -signal.SIGTERM  # the others were stopped


def test_runner_log_lines_escape_control_characters(tmp_path: Path, free_port) -> None:
    proc, _port, log = run_on_a_free_port(
        tmp_path, free_port,
        'broker = "mqtt://127.0.0.1:{port}"\n[nodes.a]\n[[nodes.a.broker]]\nport = {port}\n'
        '[[nodes.a.forward]]\nfrom = "x/\\u001b[2J\\r\\u009bfake"\nto = "y/z"\n', "--seconds", "2")
    rc = proc.returncode
    text = log.read_bytes().decode("utf-8")
    assert rc == 0, text
    assert "\x1b" not in text and "\r" not in text and "\x9b" not in text
    line = next(x for x in text.split("\n") if "a/forward#1:" in x)
    assert "x/\\x1b[2J\\r\\x9bfake -> y/z" in line


def test_children_output_is_relayed_escaped(tmp_path: Path, free_port, wait_for) -> None:
    # a driver logs its port; a port from the file with an escape sequence must not reach the terminal raw
    proc, _port, log = run_on_a_free_port(
        tmp_path, free_port,
        'broker = "mqtt://127.0.0.1:{port}"\n[nodes.a]\n[[nodes.a.broker]]\nport = {port}\n'
        '[[nodes.a.driver]]\ndriver = "icub"\noptions = { port = "/nonexistent/tty\\u001b[2Jx" }\n',
        wait_for=wait_for, ready="tty\\x1b[2Jx")
    proc.send_signal(signal.SIGTERM)
    finish(proc)
    text = log.read_bytes().decode("utf-8")
    assert "\x1b" not in text and "tty\\x1b[2Jx" in text, text
