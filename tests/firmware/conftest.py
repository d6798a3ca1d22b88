"""Fixtures for the firmware tests: the LED-board image built with arm-none-eabi-gcc and booted in
QEMU (lm3s6965evb, its UART on a TCP socket chardev), or the Python LED-board mock on a pty; a
client that speaks protocol v1 frames to either over pyserial."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import serial

from ferhal.protocol import Deframer, ExpressionMessage, StatusMessage, frame

ROOT = Path(__file__).resolve().parents[2]
FIRMWARE = ROOT / "firmware" / "led_board"
#: firmware_mocks/led_board.toml, as literals: the category names in docs/PROTOCOL.md order and colours.
COLOURS = {
    0: ("neutral", "#ffffff"), 1: ("happy", "#ffd700"), 2: ("sad", "#1e90ff"), 3: ("surprise", "#ff8c00"),
    4: ("fear", "#8a2be2"), 5: ("disgust", "#32cd32"), 6: ("anger", "#ff0000"), 7: ("contempt", "#8b4513"),
}
TEST_HEARTBEAT_MS = 1000
_COUNTS = re.compile(r"showing (\w+) (#[0-9a-f]{6}); shown (\d+); bad frames (\d+)")


def tool_or_fail(name: str, package: str) -> str:
    """The path of a tool .ci/run installs; a missing one fails the test (no silent skip)."""
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is not installed (Debian package {package}; .ci/run installs it)")
    return path


def make_firmware(build: Path, *options: str) -> Path:
    """Build the image into ``build`` with ``make`` options; returns the ELF."""
    tool_or_fail("arm-none-eabi-gcc", "gcc-arm-none-eabi")
    cmd = ["make", "-s", "-C", str(FIRMWARE), f"BUILD={build}", f"PYTHON={sys.executable}", *options]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return build / "led_board.elf"


@pytest.fixture(scope="session")
def firmware_elf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The LED-board image for the tests (heartbeat 1 s, so a heartbeat test stays short)."""
    return make_firmware(tmp_path_factory.mktemp("fw") / "m3", f"HEARTBEAT_MS={TEST_HEARTBEAT_MS}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class PortTaken(AssertionError):
    """QEMU could not bind its UART's port: another program took it after it was picked."""


class Qemu:
    """qemu-system-arm running the image, its UART0 a TCP server on 127.0.0.1 that waits for a client."""

    def __init__(self, elf: Path, log_dir: Path, port: int | None = None) -> None:
        self.elf = elf
        self.port = port or free_port()
        self.picked = port is None  # picked free and released: another program may take it before QEMU binds it
        self.log_dir = log_dir
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def command(self, *extra: str) -> list[str]:
        return [tool_or_fail("qemu-system-arm", "qemu-system-arm"), "-M", "lm3s6965evb", "-kernel", str(self.elf),
                "-display", "none", "-monitor", "none", "-nodefaults", "-net", "none",
                "-serial", f"tcp:127.0.0.1:{self.port},server=on,wait=on", *extra]

    def start(self) -> Qemu:
        """Start QEMU and wait until it listens; a first start on a picked port that another program took in
        the meantime ("Address already in use") moves to a new port, at most twice."""
        for _attempt in range(2 if self.picked and self.starts == 0 else 0):
            try:
                return self._start_once()
            except PortTaken:
                self.port = free_port()
        return self._start_once()

    def _start_once(self) -> Qemu:
        self.starts += 1
        with open(self.log_dir / f"qemu-{self.port}-{self.starts}.log", "wb") as log:
            self.proc = subprocess.Popen(self.command(), stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 10
        from ferhal.topology.runner import listens  # QEMU itself must listen: a foreign listener does not count

        # QEMU holds the guest until a client connects (connecting here would be its one client: /proc is read)
        while not _listening(self.port) or listens(self.proc.pid, self.port) is False:
            if self.proc.poll() is not None:
                text = self.log()
                error = PortTaken if "address already in use" in text.lower() else AssertionError
                raise error(f"qemu exited with {self.proc.returncode}: {text}")
            if time.monotonic() > deadline:
                raise AssertionError(f"qemu did not listen on {self.port} within 10 s: {self.log()}")
            time.sleep(0.02)
        return self

    def log(self) -> str:
        logs = sorted(self.log_dir.glob(f"qemu-{self.port}-*.log"))
        return logs[-1].read_text(errors="replace")[-2000:] if logs else ""

    def kill(self) -> None:
        """Pull the plug: SIGKILL, no goodbye on the UART."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)
        self.proc = None

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


def _listening(port: int) -> bool:
    """Whether something listens on port, by /proc (connecting would be QEMU's one client)."""
    want = f"0100007F:{port:04X}"
    try:
        with open("/proc/net/tcp", encoding="ascii") as f:
            return any(line.split()[1] == want and line.split()[3] == "0A" for line in list(f)[1:])
    except OSError:
        return False


@dataclass
class Counters:
    """What a board's status detail says: the category shown, its colour and the counters."""

    what: str
    colour: str
    shown: int
    bad: int


def counters(status: StatusMessage) -> Counters:
    m = _COUNTS.search(status.detail or "")
    assert m, f"status detail {status.detail!r} does not say what the board shows"
    return Counters(m.group(1), m.group(2), int(m.group(3)), int(m.group(4)))


class Uart:
    """A host end of the board's serial line: frames out, statuses in (the Python codec decodes them)."""

    def __init__(self, url: str) -> None:
        self.port = serial.serial_for_url(url, baudrate=115200, timeout=0.01)
        self.deframer = Deframer()
        self.statuses: list[StatusMessage] = []
        self.seq = 0
        self.category: int | None = None

    #: 115200 baud, 8N1: 10 bits a byte. The pty (QEMU's serial backend) takes bytes at memory speed, far
    #: faster than the real line; an unpaced 9 KB write overflowed the emulated board's receive buffer and lost
    #: the frame sent after it (flaky on a quiet machine), which a real 115200-baud line cannot do.
    LINE_BYTES_PER_S = 115200 // 10
    PIECE = 256

    def write(self, data: bytes) -> None:
        """Send ``data`` at the line's rate (statuses are read meanwhile, so the board's replies never back up)."""
        started = time.monotonic()
        for i in range(0, len(data), self.PIECE):
            self.port.write(data[i:i + self.PIECE])
            due = started + (i + self.PIECE) / self.LINE_BYTES_PER_S
            wait = due - time.monotonic()
            if wait > 0:
                self.poll(wait)

    def poll(self, seconds: float = 0.05) -> None:
        """Read what has arrived within ``seconds``."""
        end = time.monotonic() + seconds
        while True:
            chunk = self.port.read(max(1, self.port.in_waiting))
            for msg in self.deframer.feed(chunk):
                if isinstance(msg, StatusMessage):
                    self.statuses.append(msg)
            if time.monotonic() >= end:
                return

    def wait_status(self, pred: Callable[[StatusMessage], bool], after: int = 0, timeout: float = 10.0,
                    what: str = "a status") -> StatusMessage:
        """The first status from index ``after`` on that satisfies ``pred``; fail after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            for st in self.statuses[after:]:
                if pred(st):
                    return st
            if time.monotonic() > deadline:
                shown = [s.detail for s in self.statuses[-5:]]
                pytest.fail(f"no {what} within {timeout:g} s; last statuses: {shown}")
            self.poll(0.01)

    def expression(self, category: int) -> bytes:
        self.seq += 1
        return frame(ExpressionMessage(seq=self.seq, stamp=self.seq, source="host", category=category))

    def probe(self, avoid: int | None = None, timeout: float = 10.0) -> tuple[StatusMessage, Counters]:
        """Send an expression of a category the board is not showing (nor ``avoid``) and wait for the
        status that shows it: proof that the board still works, and its counters."""
        category = next(c for c in (1, 2, 6, 3) if c not in (self.category, avoid))
        mark = len(self.statuses)
        self.write(self.expression(category))
        name, colour = COLOURS[category]
        st = self.wait_status(lambda s: f"showing {name} {colour};" in (s.detail or ""), after=mark,
                              timeout=timeout, what=f"status showing {name}")
        self.category = category
        return st, counters(st)

    counters = staticmethod(counters)

    def close(self) -> None:
        self.port.close()


@dataclass
class Board:
    """One LED board under test: where its serial line is, and how to start it again."""

    kind: str
    url: str
    qemu: Qemu | None = None
    proc: subprocess.Popen[str] | None = None

    def connect(self) -> Uart:
        """A client on the board's UART, having read its boot status."""
        uart = Uart(self.url)
        uart.wait_status(lambda s: True, what="the boot status")
        return uart


def start_mock(name: str, heartbeat: float) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "ferhal.firmware_mocks.cli", "led-board", "--name", name, "--heartbeat", str(heartbeat)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    assert proc.stdout is not None
    path = proc.stdout.readline().strip()
    assert path.startswith("/dev/"), f"the mock printed {path!r}"
    return proc, path


@pytest.fixture(params=["qemu", "mock"])
def board(request: pytest.FixtureRequest, firmware_elf: Path, tmp_path: Path) -> Iterator[Board]:
    """The firmware in QEMU, or the Python mock: the same behavioural tests run against both."""
    if request.param == "qemu":
        qemu = Qemu(firmware_elf, tmp_path).start()
        try:
            yield Board("qemu", qemu.url, qemu=qemu)
        finally:
            qemu.kill()
    else:
        proc, path = start_mock("ledboard", TEST_HEARTBEAT_MS / 1000)
        try:
            yield Board("mock", path, proc=proc)
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture()
def qemu_board(firmware_elf: Path, tmp_path: Path) -> Iterator[Board]:
    """The firmware in QEMU only (for what the Python mock does not do: the strict codec, restarts)."""
    qemu = Qemu(firmware_elf, tmp_path).start()
    try:
        yield Board("qemu", qemu.url, qemu=qemu)
    finally:
        qemu.kill()


@pytest.fixture()
def uart_of() -> Iterator[Callable[[Board], Uart]]:
    """Connect clients to boards; all are closed at the end of the test."""
    opened: list[Uart] = []

    def connect(b: Board) -> Uart:
        u = b.connect()
        opened.append(u)
        return u

    yield connect
    for u in opened:
        u.close()


@pytest.fixture()
def link_cmd() -> Callable[[str, str, str], list[str]]:
    """The ferhal-link command line for (serial URL, device name, broker URL), unchanged from a user's."""

    def command(url: str, name: str, broker_url: str) -> list[str]:
        return [sys.executable, "-m", "ferhal.link", "--serial", url, "--name", name, "--broker", broker_url, "-v",
                "--backoff-max", "0.5"]

    return command


@pytest.fixture()
def processes() -> Iterator[Callable[..., subprocess.Popen[Any]]]:
    """Start child processes with output in a file; all are stopped (SIGTERM, then SIGKILL) at the end."""
    procs: list[subprocess.Popen[Any]] = []

    def start(cmd: list[str], log: Path) -> subprocess.Popen[Any]:
        with open(log, "wb") as out:
            p = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture()
def c_driver_build() -> Callable[..., Path]:
    """Build protocol/c's test driver with the host gcc and extra flags: (folder, *flags) -> executable."""

    def build(folder: Path, *flags: str) -> Path:
        proto = ROOT / "protocol" / "c"
        gcc = tool_or_fail("gcc", "gcc")
        exe = folder / "driver"
        cmd = [gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O1", *flags, "-I", str(proto),
               str(proto / "ferhal_proto.c"), str(proto / "tests" / "driver.c"), "-o", str(exe)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        return exe

    return build
