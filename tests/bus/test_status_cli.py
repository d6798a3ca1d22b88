"""``ferhal status``: the node overview from the statuses on a real broker, run as a user runs it."""

from __future__ import annotations

import json
import os
import pty
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import ferhal
from ferhal.protocol import State, StatusMessage, now_us

FERHAL = str(Path(sys.executable).with_name("ferhal"))


def status(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([FERHAL, "status", *args], capture_output=True, text=True, timeout=timeout)


def row(out: str, node: str) -> str:
    lines = [line for line in out.splitlines() if line.split(" ", 1)[0] == node]
    assert len(lines) == 1, out
    return lines[0]


def test_status_lists_every_node_with_state_detail_age_and_stale_marks(broker, closing) -> None:
    alpha = closing(ferhal.connect(broker.url, node="alpha"))
    alpha.set_status(State.ONLINE, "face board on /dev/ttyACM0")
    assert alpha.flush(5)
    old = now_us() - 65_000_000  # 65 s ago: no heartbeat since, so stale unless offline
    with ferhal.connect(broker.url) as pub:
        pub.publish("ferhal/status/beta", StatusMessage(state=State.FAULT, detail="port lost", source="beta",
                                                        stamp=old), qos=1, retain=True)
        pub.publish("ferhal/status/gamma", StatusMessage(state=State.OFFLINE, source="gamma", stamp=old),
                    qos=1, retain=True)
    r = status("--broker", broker.url, "--listen", "1")
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[0].split() == ["NODE", "STATE", "AGE", "DETAIL"]
    a, b, g = row(r.stdout, "alpha"), row(r.stdout, "beta"), row(r.stdout, "gamma")
    assert a.split()[1] == "online" and "STALE" not in a and a.endswith("face board on /dev/ttyACM0")
    assert b.split()[1:3] == ["fault", "STALE"] and " 1m0" in b and b.endswith("port lost")
    assert g.split()[1] == "offline" and "STALE" not in g  # offline: nothing to wait for
    r = status("--broker", broker.url, "--listen", "1", "--json")
    nodes = {n["node"]: n for n in json.loads(r.stdout)}
    assert nodes["beta"]["stale"] is True and nodes["beta"]["retained"] is True and nodes["beta"]["age_s"] > 60
    assert nodes["alpha"]["state"] == "online" and nodes["alpha"]["stale"] is False
    r = status("--broker", broker.url, "--listen", "1", "--stale", "100", "--json")
    assert json.loads(r.stdout)[1]["stale"] is False  # beta again, with a longer --stale


def test_status_finds_nodes_by_their_heartbeat_when_nothing_is_retained(broker) -> None:
    # A broker that keeps retained messages from wildcard subscribers behaves like this one with nothing
    # retained: only the heartbeat, a re-publish every period, can reach `ferhal status`.
    stop = threading.Event()

    def heartbeat() -> None:
        with ferhal.connect(broker.url) as pub:
            stop.wait(1.5)  # after ferhal status has subscribed, and found nothing retained
            for seq in range(100):
                if stop.is_set():
                    break
                # the sender's clock is 2 minutes behind: its live heartbeat is fresh all the same
                pub.publish("ferhal/status/delta", StatusMessage(state=State.ONLINE, source="delta", seq=seq,
                                                                 stamp=now_us() - 120_000_000), qos=1)
                stop.wait(0.5)

    t = threading.Thread(target=heartbeat, daemon=True)
    t.start()
    try:
        r = status("--broker", broker.url, "--listen", "3")
    finally:
        stop.set()
        t.join(10)
    assert r.returncode == 0, r.stderr
    delta = row(r.stdout, "delta")
    assert delta.split()[1] == "online" and "STALE" not in delta


def test_status_with_no_statuses_says_so(broker) -> None:
    r = status("--broker", broker.url, "--listen", "0.5")
    assert r.returncode == 1
    assert r.stderr.startswith("ferhal status: no node statuses on ferhal/status/#")
    assert len(r.stderr.strip().splitlines()) == 1


def test_status_without_a_broker_says_how_to_start_one(free_port) -> None:
    r = status("--broker", f"mqtt://127.0.0.1:{free_port()}")
    assert r.returncode == 1
    assert r.stderr.startswith("ferhal status: cannot reach broker mqtt://127.0.0.1:")
    assert "ferhal-broker" in r.stderr and "--broker" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args", [["--listen", "nan"], ["--stale", "-1"], ["--broker", "http://x"], ["--bogus"]])
def test_status_bad_options_exit_2(args: list[str]) -> None:
    r = status(*args)
    assert r.returncode == 2 and r.stderr.startswith("ferhal status: ")
    assert len(r.stderr.strip().splitlines()) == 1


def test_status_escapes_what_the_bus_sends(broker) -> None:
    with ferhal.connect(broker.url) as pub:
        pub.publish("ferhal/status/evil", StatusMessage(state=State.ONLINE, detail="x\x1b[2J\u009b31m", source="evil"),
                    qos=1, retain=True)
    r = status("--broker", broker.url, "--listen", "0.5")
    assert r.returncode == 0
    assert row(r.stdout, "evil").endswith(r"x\x1b[2J\x9b31m")
    assert "\x1b" not in r.stdout and "\u009b" not in r.stdout


def test_status_watch_without_a_terminal_prints_a_line_per_change(broker, closing) -> None:
    node = closing(ferhal.connect(broker.url, node="eps"))
    node.set_status(State.ONLINE, "ready")
    assert node.flush(5)
    proc = subprocess.Popen([FERHAL, "status", "--watch", "--listen", "0.5", "--broker", broker.url],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
        reader.start()
        deadline = time.monotonic() + 15
        while not any(line.startswith("eps ") for line in lines) and time.monotonic() < deadline:
            time.sleep(0.05)
        node.set_status(State.FAULT, "serial port lost")
        while not any("eps fault serial port lost" in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert any(line.endswith(" eps fault serial port lost\n") for line in lines), lines
        with ferhal.connect(broker.url) as other:  # an empty retained payload clears the status
            other.publish("ferhal/status/eps", b"", qos=1, retain=True)
        while not any("eps gone" in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert any(line.endswith(" eps gone (its status was cleared)\n") for line in lines), lines
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    assert not any("\x1b" in line for line in lines)


def test_status_watch_on_a_terminal_redraws_in_place(broker, closing) -> None:
    node = closing(ferhal.connect(broker.url, node="zeta"))
    node.set_status(State.ONLINE, "ready")
    assert node.flush(5)
    master, slave = pty.openpty()
    proc = subprocess.Popen([FERHAL, "status", "--watch", "--broker", broker.url], stdout=slave,
                            stderr=subprocess.PIPE)
    os.close(slave)
    buf = b""
    try:
        deadline = time.monotonic() + 15
        while buf.count(b"\x1b[H\x1b[2J") < 2 or b"zeta" not in buf:
            assert time.monotonic() < deadline, buf[-400:]
            if select.select([master], [], [], 0.5)[0]:
                buf += os.read(master, 65536)
        frame = buf.rsplit(b"\x1b[H\x1b[2J", 1)[1]
        assert b"NODE" in frame and b"zeta" in frame and b"ready" in frame
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
        os.close(master)


def test_age_text_and_the_board_core() -> None:
    from ferhal.status_cli import Board, age_text

    assert [age_text(s) for s in (0.44, 12.2, 303, 7440, 266400, -3.0)] == [
        "0.4s", "12s", "5m03s", "2h04m", "3d02h", "-3.0s"]
    board = Board(max_nodes=2)
    t0 = 1_700_000_000_000_000
    old = StatusMessage(state=State.ONLINE, source="a", stamp=t0 - 30_000_000)
    assert board.update("ferhal/status/a", old, retained=True, now=t0) == "a"
    assert board.update("ferhal/status/a", old.replace(seq=1), retained=True, now=t0) is None  # same state
    assert board.update("ferhal/status/b", old.replace(source="b"), retained=False, now=t0) == "b"
    assert board.update("ferhal/status/c", old.replace(source="c"), retained=False, now=t0) is None  # over the cap
    assert board.update("other/topic", old, retained=False, now=t0) is None
    rows = {r.node: r for r in board.rows(t0 + 1_000_000, stale_s=15)}
    assert rows["a"].age_s == 31.0 and rows["a"].stale  # retained: aged from its stamp
    assert rows["b"].age_s == 1.0 and not rows["b"].stale  # live: aged from its arrival
    assert board.ignored == 2 and board.remove("ferhal/status/a") == "a" and board.remove("ferhal/status/a") is None
