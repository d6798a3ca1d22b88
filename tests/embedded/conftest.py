"""Fixtures for the embedded tests: the C codec built with gcc (plain and sanitized), a driver client,
and LED-board mock processes."""

from __future__ import annotations

import selectors
import shutil
import signal
import struct
import subprocess
import sys
from collections.abc import Iterator
from importlib.resources import files
from pathlib import Path
from typing import Any

import pytest

from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, Kind, StatusMessage

C_DIR = Path(str(files("ferhal.protocol") / "c"))
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
SANITIZE = ["-g", "-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]


def gcc_or_skip() -> str:
    """The gcc executable, or skip the test with the reason."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed: the C codec tests need it (Debian package gcc)")
    return gcc


def build(out: Path, sources: list[str], extra: list[str]) -> Path:
    """Compile sources from protocol/c into ``out`` with the strict flags plus ``extra``."""
    cmd = [gcc_or_skip(), *STRICT, *extra, "-I", str(C_DIR), *(str(C_DIR / s) for s in sources), "-o", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stderr}"
    return out


class Driver:
    """A running test driver: one request line in, one answer line out (a stream: lines up to 'end')."""

    def __init__(self, exe: Path) -> None:
        self.proc = subprocess.Popen(
            [str(exe)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1
        )

    def ask(self, line: str) -> str:
        assert self.proc.stdin and self.proc.stdout
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline()
        if not answer:
            raise AssertionError(f"driver died on {line[:80]!r}: {self.stderr()}")
        return answer.rstrip("\n")

    def stream(self, line: str) -> list[str]:
        out = []
        while True:
            out.append(self.ask(line) if not out else self._next())
            if out[-1].startswith("end"):
                return out

    def _next(self) -> str:
        assert self.proc.stdout
        answer = self.proc.stdout.readline()
        if not answer:
            raise AssertionError(f"driver died mid-stream: {self.stderr()}")
        return answer.rstrip("\n")

    def batch(self, lines: list[str], timeout: float = 120) -> list[str]:
        """Send many one-answer commands at once (for fuzzing); the driver must answer every one."""
        self.close()
        proc = subprocess.run(
            self.proc.args, input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=timeout
        )
        assert proc.returncode == 0, f"driver exited {proc.returncode}: {proc.stderr[-3000:]}"
        out = proc.stdout.splitlines()
        assert len(out) == len(lines), f"{len(out)} answers to {len(lines)} commands: {proc.stderr[-3000:]}"
        return out

    def stderr(self) -> str:
        self.proc.kill()
        assert self.proc.stderr
        return self.proc.stderr.read()[-3000:]

    def close(self) -> None:
        if self.proc.poll() is None:
            assert self.proc.stdin
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture(scope="session")
def c_build(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The driver built three times: strict warnings only, with ASan + UBSan, and for i386 (-m32, a
    32-bit size_t as on a microcontroller; Debian package gcc-multilib)."""
    d = tmp_path_factory.mktemp("cbuild")
    srcs = ["ferhal_proto.c", "tests/driver.c"]
    return {
        "plain": build(d / "driver", srcs, ["-O2"]),
        "asan": build(d / "driver_asan", srcs, SANITIZE),
        "m32": build(d / "driver_m32", srcs, ["-O2", "-m32"]),
    }


@pytest.fixture(scope="session")
def steps_build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The driver built with -DFERHAL_COUNT_STEPS: its ``C <hex>`` command reports decode work."""
    return build(tmp_path_factory.mktemp("steps") / "driver_steps", ["ferhal_proto.c", "tests/driver.c"],
                 ["-O1", "-DFERHAL_COUNT_STEPS"])


@pytest.fixture()
def steps_driver(steps_build: Path) -> Iterator[Driver]:
    drv = Driver(steps_build)
    yield drv
    drv.close()


@pytest.fixture(params=["plain", "asan", "m32"])
def driver(request: pytest.FixtureRequest, c_build: dict[str, Path]) -> Iterator[Driver]:
    drv = Driver(c_build[request.param])
    yield drv
    drv.close()


@pytest.fixture()
def asan_driver(c_build: dict[str, Path]) -> Iterator[Driver]:
    drv = Driver(c_build["asan"])
    yield drv
    drv.close()


# ------------------------------------------------------------------ the driver's line format


def half_hex(x: float) -> str:
    return struct.pack(">e", x).hex()


def f32_hex(x: float) -> str:
    return struct.pack(">f", x).hex()


def fields(msg: Any, *, floats: str = "half") -> str:
    """A message in the driver's field format; floats as half bits (decode output) or f32 bits (encode input)."""
    fx = half_hex if floats == "half" else f32_hex
    parts = [f"kind={int(msg.kind)}", f"seq={msg.seq}", f"stamp={msg.stamp}", f"source={msg.source.encode().hex()}"]
    if msg.kind is Kind.EXPRESSION:
        assert isinstance(msg, ExpressionMessage)
        parts.append(f"category={int(msg.category)}")
        for name in ("confidence", "votes", "scores", "valence", "arousal", "face", "frame", "raw"):
            v = getattr(msg, name)
            if v is None:
                continue
            if name in ("confidence", "valence", "arousal"):
                parts.append(f"{name}={fx(v)}")
            elif name == "scores":
                parts.append("scores=" + ",".join(fx(x) for x in v))
            elif name in ("votes", "face"):
                parts.append(f"{name}=" + ",".join(str(x) for x in v))
            else:
                parts.append(f"{name}={int(v)}")
    elif msg.kind is Kind.FRAME:
        assert isinstance(msg, FrameMessage)
        parts += [f"width={msg.width}", f"height={msg.height}", f"encoding={int(Encoding(msg.encoding))}",
                  f"data={msg.data.hex()}"]
    else:
        assert isinstance(msg, StatusMessage)
        parts.append(f"state={int(msg.state)}")
        if msg.detail is not None:
            parts.append(f"detail={msg.detail.encode().hex()}")
    return " ".join(parts)


@pytest.fixture()
def to_fields() -> Any:
    return fields


@pytest.fixture()
def c_compile() -> Any:
    """build(out, sources, extra) for a test's own C program; SANITIZE is the sanitizer flag list."""
    build.SANITIZE = SANITIZE  # type: ignore[attr-defined]
    return build


class Processes:
    """Starts ``ferhal-mock led-board`` (or anything) as child processes and stops them all at the end."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[str]] = []

    def start(self, *args: str) -> tuple[subprocess.Popen[str], str]:
        """A LED board with ``args``, and the first line it prints (its pty path, or its CAN address)."""
        proc = subprocess.Popen(
            [sys.executable, "-m", "ferhal.firmware_mocks.cli", "led-board", *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        self.procs.append(proc)
        return proc, self.first_line(proc)

    @staticmethod
    def first_line(proc: subprocess.Popen[str], timeout: float = 20.0) -> str:
        """The process's first stdout line, or fail (and kill it) when none comes within ``timeout`` s."""
        assert proc.stdout is not None
        with selectors.DefaultSelector() as sel:
            sel.register(proc.stdout, selectors.EVENT_READ)
            ready = sel.select(timeout)
        line = proc.stdout.readline().strip() if ready else ""
        if not line:
            proc.kill()
            _, err = proc.communicate(timeout=10)
            raise AssertionError(f"{proc.args[3:5]} printed no first line within {timeout:g} s: {err[-2000:]}")
        return line

    @staticmethod
    def stop(proc: subprocess.Popen[Any], sig: int = signal.SIGTERM) -> int:
        """Signal ``proc`` and return its exit status (killed, and so non-zero, after 10 s)."""
        if proc.poll() is None:
            proc.send_signal(sig)
        try:
            return proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()

    def stop_all(self) -> None:
        for proc in self.procs:
            self.stop(proc)


@pytest.fixture
def boards() -> Iterator[Processes]:
    """Start LED-board mocks with ``boards.start(...)``; all are stopped after the test."""
    procs = Processes()
    yield procs
    procs.stop_all()
