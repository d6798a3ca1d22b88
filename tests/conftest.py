"""Shared fixtures: real brokers on free loopback ports (mosquitto always, ferhal-broker once it exists), helpers,
and the skip gate: a skip that is not on SKIP_ALLOW (or in an area FERHAL_CI_ALLOW_SKIP names) fails the run."""

from __future__ import annotations

import getpass
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

MOSQUITTO = "/usr/sbin/mosquitto"

# --------------------------------------------------------------------------- the skip gate

#: The skips a full run on a fresh machine (after .ci/run's installs) is expected to have:
#: (test id pattern, reason pattern, why it is acceptable). Any other skip is a failure.
SKIP_ALLOW: list[tuple[str, str, str]] = [
    (r"tests/fer/test_esr9_export\.py::test_real_base_file_loads_and_exports",
     r"real ESR-9 base weights not at",
     "the ESR-9 weights may not be redistributed; set FERHAL_ESR9_DIR to a copy you obtained"),
    (r"tests/broker/test_robustness\.py::test_malformed_packet_closes_only_that_connection\[.*"
     r"(puback-too-long|pingreq-with-body)",
     r"tolerates",
     "mosquitto tolerates these packets and the spec has no MUST-close for them: checked on ferhal only"),
    (r"tests/record/test_live\.py::test_full_disk_is_a_clear_error",
     r"cannot mount a tmpfs here",
     "mounting needs root (CAP_SYS_ADMIN); test_file_size_limit_is_a_clear_error covers the same path with EFBIG"),
    (r"tests/system/test_(multihost|keepalive|rabbitmq)\.py::",
     r"multi-host tests: (network namespaces need root|this machine forbids network namespaces|the ip command)",
     "namespaces need root and a kernel that allows them; CI runs as root (issue 13)"),
]
ALLOW_ENV = "FERHAL_CI_ALLOW_SKIP"


def _allowed_areas() -> list[str]:
    return [a.strip() for a in os.environ.get(ALLOW_ENV, "").split(",") if a.strip()]


def _in_area(nodeid: str, area: str) -> bool:
    """True if ``area`` is a folder of the test's path or a ``_``-separated word of its file name."""
    path = nodeid.split("::", 1)[0]
    parts = path.split("/")
    return area in parts[:-1] or area in Path(parts[-1]).stem.split("_")


def _skip_verdict(nodeid: str, reason: str) -> str | None:
    """None if this skip is allowed by SKIP_ALLOW; "env" if only FERHAL_CI_ALLOW_SKIP allows it; else "no"."""
    for id_re, reason_re, _why in SKIP_ALLOW:
        if re.search(id_re, nodeid) and re.search(reason_re, reason):
            return None
    return "env" if any(_in_area(nodeid, a) for a in _allowed_areas()) else "no"


_ENV_ALLOWED: list[str] = []
_UNEXPECTED_COLLECT: list[str] = []  # module-level skips: failing their collection would stop the whole run


def _reason(report: pytest.BaseReport) -> str:
    lr = report.longrepr
    if isinstance(lr, tuple) and len(lr) == 3:
        return str(lr[2])
    return str(lr)


def _unexpected(reason: str) -> str:
    return (f"unexpected skip ({reason}): not on SKIP_ALLOW in tests/conftest.py; install what it needs, "
            f"fix it, or allow its area with {ALLOW_ENV}=AREA")


def _gate(report: pytest.BaseReport, collecting: bool = False) -> None:
    if not report.skipped or hasattr(report, "wasxfail"):
        return
    reason = _reason(report)
    verdict = _skip_verdict(report.nodeid, reason)
    if verdict == "env":
        _ENV_ALLOWED.append(f"{report.nodeid}: {reason}")
    elif verdict == "no" and collecting:
        _UNEXPECTED_COLLECT.append(f"{report.nodeid}: {_unexpected(reason)}")
    elif verdict == "no":
        report.outcome = "failed"
        report.longrepr = _unexpected(reason)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    _gate(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector) -> Iterator[None]:
    outcome = yield
    _gate(outcome.get_result(), collecting=True)


@pytest.hookimpl(tryfirst=True)
def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if _UNEXPECTED_COLLECT and session.exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    tr = terminalreporter
    if _UNEXPECTED_COLLECT:
        tr.write_sep("=", "unexpected skips (the run fails)", red=True, bold=True)
        for line in _UNEXPECTED_COLLECT:
            tr.write_line(f"FAILED {line}", red=True)
    areas = _allowed_areas()
    if not areas:
        return
    tr.write_sep("!", f"{ALLOW_ENV}={','.join(areas)}: skips in these areas were ALLOWED", red=True, bold=True)
    for line in _ENV_ALLOWED:
        tr.write_line(f"  allowed skip: {line}", red=True)
    if not _ENV_ALLOWED:
        tr.write_line("  (no test of these areas skipped)")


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
        from ferhal.topology.runner import listens  # this process must listen: a foreign listener does not count

        while listens(self.proc.pid, self.port) is False or not _accepts(self.port):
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
        for _attempt in range(2):  # the port was picked free and released: another program may have taken it
            try:
                b.start()
                return b
            except RuntimeError:
                b.kill()
                b.port = free_port()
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


@pytest.fixture
def dead_port() -> Iterator[Callable[[], int]]:
    """Ports where nothing listens, for "cannot connect" tests: each is held bound (never listening) until the
    test ends, so no other program can start listening there meanwhile and a connection is always refused."""
    held: list[socket.socket] = []

    def take() -> int:
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        held.append(s)
        return int(s.getsockname()[1])

    yield take
    for s in held:
        s.close()
