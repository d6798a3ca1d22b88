"""Wills outlive a broker crash: with persistence, the wills of connections a SIGKILL cut are published when the
broker starts again (MQTT 3.1.1 §3.1.2.5: a connection closed without DISCONNECT publishes its will; a crash
closes every one). So a node that died while the broker was down does not stay "online" for ever from its
restored retained status. A clean DISCONNECT before the crash, or a clean broker stop, publishes nothing."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
from broker_helpers import BrokerProc, Paho, _stop, _wait_listening, broker_command, free_port, uid, wait_for


def _start(tmp: Path, port: int, run: int) -> BrokerProc:
    logf = tmp / f"broker-{run}.log"
    with open(logf, "wb") as fh:
        p = subprocess.Popen(broker_command() + ["--port", str(port), "-v", "--persistence", str(tmp / "store")],
                             stdout=fh, stderr=subprocess.STDOUT)
    b = BrokerProc("ferhal", port, p, logf)
    _wait_listening(b, port)
    return b


def _retained(port: int, pattern: str, n: int) -> dict[str, bytes]:
    reader = Paho(port, client_id=uid("reader"))
    reader.connect()
    reader.subscribe((pattern, 1))
    got = {m.topic: m.payload for m in reader.expect(n)}
    reader.disconnect()
    return got


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_wills_of_connections_a_crash_cut_are_published_on_restart(tmp_path: Path, sig: signal.Signals) -> None:
    port = free_port()
    b = _start(tmp_path, port, 1)
    t = uid("wills")
    clients = {}
    try:
        for name in ("alive", "left"):
            c = Paho(port, client_id=uid(name), will=(f"{t}/{name}", b"offline: " + name.encode(), 1, True))
            c.connect()
            c.publish(f"{t}/{name}", b"online", qos=1, retain=True)
            clients[name] = c
        clients["left"].disconnect()  # a clean goodbye: its will is discarded (the control)
        left_id = clients["left"].client_id
        wait_for(lambda: f"{left_id} (" in b.log_text() and "closing: DISCONNECT" in b.log_text(), 10,
                 "the broker to take the DISCONNECT")
        time.sleep(0.5)  # and to end that connection (the store forgets its will in the same loop pass)
        b.proc.send_signal(sig)
        b.proc.wait(10)
        clients["alive"].client.loop_stop()  # it does not come back before we look
        b = _start(tmp_path, port, 2)
        got = _retained(port, f"{t}/#", 2)
        if sig == signal.SIGKILL:
            assert got == {f"{t}/alive": b"offline: alive", f"{t}/left": b"online"}, got
            assert "published 1 will(s)" in b.log_text()
        else:  # a clean stop is not the clients' abnormal end (as before): nothing is published for them
            assert got == {f"{t}/alive": b"online", f"{t}/left": b"online"}, got
        # published once: a third start publishes nothing again
        b.proc.send_signal(signal.SIGKILL)
        b.proc.wait(10)
        writer = _start(tmp_path, port, 3)
        assert _retained(port, f"{t}/#", 2) == got
        b = writer
    finally:
        _stop(b)
