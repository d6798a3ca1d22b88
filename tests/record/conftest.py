"""Helpers for the record/replay tests: a recorder subprocess that says when it is subscribed, and a collector."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

FERHAL = str(Path(sys.executable).with_name("ferhal"))


class RecorderProc:
    """``ferhal record`` in its own process; ``started()`` once it has printed its 'recording' line."""

    def __init__(self, out: Path, url: str, *args: str, preexec_fn=None) -> None:
        self.out = out
        self.err_path = out.with_suffix(".stderr")
        err = open(self.err_path, "wb")
        self.proc = subprocess.Popen([FERHAL, "record", "-o", str(out), "--broker", url, *args],
                                     stdout=subprocess.DEVNULL, stderr=err, preexec_fn=preexec_fn)
        err.close()
        deadline = time.monotonic() + 20
        while "recording" not in self.stderr():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.kill()
                pytest.fail(f"the recorder did not start: {self.stderr()[-2000:]}")
            time.sleep(0.05)
        time.sleep(0.2)  # the SUBACK came before the line: retained messages are on their way

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace") if self.err_path.exists() else ""

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.proc.wait(timeout=timeout)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)


@pytest.fixture
def recorder() -> Iterator[type[RecorderProc]]:
    """Start recorders with ``recorder(out, url, *args)``; each one still running at the end is killed."""
    started: list[RecorderProc] = []

    class Tracked(RecorderProc):
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            started.append(self)

    yield Tracked
    for r in started:
        r.kill()


class Collector:
    """A raw subscriber that keeps (topic, payload, retain flag, arrival time) of everything on ``#``."""

    def __init__(self, url: str, pattern: str = "#") -> None:
        import paho.mqtt.client as mqtt
        from paho.mqtt.enums import CallbackAPIVersion

        from ferhal.bus.url import parse_url

        u = parse_url(url)
        self.got: list[tuple[str, bytes, bool, float]] = []
        self.lock = threading.Lock()
        self.ready = threading.Event()
        self.c = mqtt.Client(callback_api_version=CallbackAPIVersion.VERSION2)
        self.c.on_connect = lambda c, *a: c.subscribe(pattern, 0)
        self.c.on_subscribe = lambda *a: self.ready.set()
        self.c.on_message = self._on
        self.c.connect(u.host, u.port)
        self.c.loop_start()
        if not self.ready.wait(10):
            raise RuntimeError("collector could not subscribe")

    def _on(self, c, userdata, msg) -> None:
        with self.lock:
            self.got.append((msg.topic, bytes(msg.payload), bool(msg.retain), time.monotonic()))

    def items(self) -> list[tuple[str, bytes, bool, float]]:
        with self.lock:
            return list(self.got)

    def close(self) -> None:
        self.c.disconnect()
        self.c.loop_stop()


@pytest.fixture
def collector() -> Iterator[type[Collector]]:
    made: list[Collector] = []

    class Tracked(Collector):
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            made.append(self)

    yield Tracked
    for c in made:
        c.close()


def run_ferhal(*args: str, timeout: float = 60, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([FERHAL, *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


@pytest.fixture(name="run_ferhal")
def run_ferhal_fixture():
    return run_ferhal
