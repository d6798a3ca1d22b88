"""Shared fixtures: real brokers on free loopback ports (mosquitto always, ferhal-broker once it exists), helpers."""

from __future__ import annotations

import getpass
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

MOSQUITTO = "/usr/sbin/mosquitto"


def free_port() -> int:
    """A TCP port that was free on loopback a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(condition: Callable[[], object], timeout: float = 10.0, what: str = "condition") -> None:
    """Poll ``condition`` until it is true; fail the test after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.02)


def _accepts(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


class Broker:
    """A broker process on 127.0.0.1:port that a test can kill and start again on the same port."""

    def __init__(self, kind: str, workdir: Path, extra_conf: str = "", anonymous: bool = True) -> None:
        self.kind = kind
        self.extra_conf = extra_conf
        self.anonymous = anonymous
        self.workdir = workdir
        self.port = free_port()
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def command(self) -> list[str]:
        if self.kind == "mosquitto":
            conf = self.workdir / f"mosquitto-{self.port}.conf"
            conf.write_text(
                f"listener {self.port} 127.0.0.1\nallow_anonymous {str(self.anonymous).lower()}\n"
                f"persistence false\nlog_dest stderr\nlog_type all\n"
                # stay the user who started it (as root, mosquitto would switch to "mosquitto" and
                # lose access to files in the test's private tmp_path)
                f"user {getpass.getuser()}\n{self.extra_conf}"
            )
            return [MOSQUITTO, "-c", str(conf)]
        return [sys.executable, "-m", "ferhal.broker.cli", "--host", "127.0.0.1", "--port", str(self.port)]

    def start(self) -> None:
        self.starts += 1
        log = open(self.workdir / f"{self.kind}-{self.port}-{self.starts}.log", "wb")
        self.proc = subprocess.Popen(self.command(), stdout=log, stderr=subprocess.STDOUT)
        log.close()
        deadline = time.monotonic() + 10
        while not _accepts(self.port):
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.kind} exited with {self.proc.returncode} on port {self.port}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{self.kind} did not listen on port {self.port} within 10 s")
            time.sleep(0.02)

    def kill(self) -> None:
        """Kill the broker hard (no goodbye to its clients) and wait for it."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)
        self.proc = None

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.kill()
        self.proc = None


@pytest.fixture(params=["mosquitto", "ferhal"])
def broker(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Broker]:
    """A running broker of each kind (ferhal-broker is part of the package: if it cannot start, the test fails)."""
    kind = request.param
    if kind == "mosquitto" and not os.access(MOSQUITTO, os.X_OK):
        pytest.skip(f"{MOSQUITTO} is not installed (Debian package mosquitto)")
    b = Broker(kind, tmp_path)
    for _attempt in range(3):
        try:
            b.start()
            break
        except RuntimeError:
            b.kill()
            b.port = free_port()
    else:
        pytest.fail(f"{kind} would not start")
    try:
        yield b
    finally:
        b.stop()


@pytest.fixture
def closing() -> Iterator[Callable[[object], object]]:
    """Register buses (anything with close()) to be closed at the end of the test."""
    things: list[object] = []

    def add(thing: object) -> object:
        things.append(thing)
        return thing

    yield add
    for thing in reversed(things):
        thing.close()  # type: ignore[attr-defined]


@pytest.fixture
def mosquitto_with(tmp_path: Path) -> Iterator[Callable[..., Broker]]:
    """Start a mosquitto with extra configuration lines (TLS, passwords); stopped after the test."""
    if not os.access(MOSQUITTO, os.X_OK):
        pytest.skip(f"{MOSQUITTO} is not installed (Debian package mosquitto)")
    started: list[Broker] = []

    def start(extra_conf: str, anonymous: bool = True) -> Broker:
        b = Broker("mosquitto", tmp_path, extra_conf=extra_conf, anonymous=anonymous)
        started.append(b)
        b.start()
        return b

    yield start
    for b in started:
        b.stop()


@pytest.fixture(name="wait_for")
def wait_for_fixture() -> Callable[..., None]:
    """The poll-with-deadline helper, as a fixture (test modules cannot import conftest)."""
    return wait_for


@pytest.fixture(name="free_port")
def free_port_fixture() -> Callable[[], int]:
    return free_port
