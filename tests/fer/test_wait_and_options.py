"""ferhal-fer and ferhal-cam: fail fast without a broker (saying how to get one), --wait for it, bad options."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import ferhal
from ferhal.protocol import State, StatusMessage

FACE = str(Path(__file__).resolve().parents[2] / "ferhal" / "data" / "faces" / "astronaut.png")


def test_threads_0_is_a_bad_option(dead_port) -> None:
    proc = subprocess.run([sys.executable, "-m", "ferhal.fer.node", "--threads", "0", "--broker",
                           f"mqtt://127.0.0.1:{dead_port()}"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr  # a usage error, not "the model cannot load"
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "--threads 0: must be >= 1" in lines[0], proc.stderr
    assert "cannot load" not in proc.stderr


def test_no_broker_says_how_to_start_one(dead_port) -> None:
    for module, extra in (("ferhal.fer.node", []), ("ferhal.fer.cam", [FACE])):
        proc = subprocess.run([sys.executable, "-m", module, *extra, "--broker", f"mqtt://127.0.0.1:{dead_port()}"],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 1, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "`ferhal-broker`" in lines[0] and "--wait" in lines[0], proc.stderr


def test_wait_waits_for_the_broker(broker, tmp_path: Path, closing, wait_for) -> None:
    broker.stop()
    procs = []
    logs = {}
    for name, module, extra in (("fer", "ferhal.fer.node", ["--node", "fer-w"]),
                                ("cam", "ferhal.fer.cam", [FACE, "--loop", "--fps", "2", "--node", "cam-w"])):
        logs[name] = tmp_path / f"{name}.log"
        with open(logs[name], "wb") as out:
            procs.append(subprocess.Popen([sys.executable, "-m", module, *extra, "--broker", broker.url, "--wait"],
                                          stdout=out, stderr=subprocess.STDOUT))
    try:
        for name, path in logs.items():
            wait_for(lambda p=path: "waiting for it (--wait)" in p.read_text(), 60, f"{name} waiting for the broker")
        assert all(p.poll() is None for p in procs)
        broker.start()
        seen: dict[str, StatusMessage] = {}
        bus = closing(ferhal.connect(broker.url))
        bus.subscribe("ferhal/status/+", lambda t, m: seen.__setitem__(t, m))
        for node in ("fer-w", "cam-w"):
            wait_for(lambda n=node: seen.get(f"ferhal/status/{n}") is not None
                     and seen[f"ferhal/status/{n}"].state is State.ONLINE, 30, f"{node} online")
    finally:
        for p in procs:
            p.send_signal(signal.SIGTERM)
        codes = [p.wait(timeout=30) for p in procs]
    assert codes == [0, 0], {n: p.read_text()[-2000:] for n, p in logs.items()}
