"""A real YARP 3.5.0 (built by .ci/build-yarp) in a private network namespace: yarpserver and the yarp tools.

The module's tests run inside ``unshare -n`` semantics: the test thread enters a fresh network
namespace with only ``lo`` up (yarpserver joins a multicast group; nothing leaves loopback), and
goes back to the original namespace afterwards. Skips (area ``yarp-real``) when YARP is not built.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from ferhal.yarp import NameServer, NameServerError, query

CLONE_NEWNET = 0x40000000
YARP_VERSION = "3.5.0"


def yarp_dir() -> Path:
    """Where .ci/build-yarp put YARP (FERHAL_YARP_DIR overrides)."""
    if os.environ.get("FERHAL_YARP_DIR"):
        return Path(os.environ["FERHAL_YARP_DIR"])
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "ferhal-ci" / f"yarp-{YARP_VERSION}"


class RealYarp:
    """yarpserver on 127.0.0.1 in the namespace, and a way to start the yarp tools as peers."""

    def __init__(self, root: Path, work: Path) -> None:
        self.root = root
        self.work = work
        (work / "conf").mkdir()
        # below the ephemeral range: yarpserver hands out PORT+1, PORT+2, ... to the tools' ports, which
        # must not collide with the kernel's picks for other sockets (a fresh namespace has it free)
        self.port = 10000
        (work / "conf" / "yarp.conf").write_text(f"127.0.0.1 {self.port} yarp\n")
        self.env = dict(os.environ, LD_LIBRARY_PATH=str(root / "lib"), YARP_CONFIG_HOME=str(work / "conf"),
                        YARP_IP="127.0.0.1")
        self.procs: list[subprocess.Popen[bytes]] = []
        self.count = 0
        self.server = NameServer("127.0.0.1", self.port)
        self.server_proc = self.spawn(str(root / "bin" / "yarpserver"), "--ip", "127.0.0.1", "--socket",
                                      str(self.port), "--portdb", ":memory:", "--subdb", ":memory:")
        try:
            self.wait_registered("/root")
        except BaseException:  # pytest.fail included: never leave yarpserver behind
            self.close()
            raise

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    def spawn(self, *argv: str, stdin: bool = False) -> subprocess.Popen[bytes]:
        self.count += 1
        out = open(self.work / f"proc{self.count}.out", "wb")
        proc = subprocess.Popen(["stdbuf", "-oL", *argv], env=self.env, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.PIPE if stdin else subprocess.DEVNULL)
        out.close()
        proc.out_path = self.work / f"proc{self.count}.out"  # type: ignore[attr-defined]
        self.procs.append(proc)
        return proc

    def tool(self, *args: str, stdin: bool = False) -> subprocess.Popen[bytes]:
        """Start ``yarp ARGS...`` (output to a file: ``output(proc)``)."""
        return self.spawn(str(self.root / "bin" / "yarp"), *args, stdin=stdin)

    def run(self, *args: str, input: str | None = None, timeout: float = 30) -> subprocess.CompletedProcess[str]:
        return subprocess.run([str(self.root / "bin" / "yarp"), *args], env=self.env, input=input,
                              capture_output=True, text=True, timeout=timeout)

    @staticmethod
    def output(proc: subprocess.Popen[bytes]) -> str:
        return Path(proc.out_path).read_text(errors="replace")  # type: ignore[attr-defined]

    def wait_registered(self, name: str, timeout: float = 20) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                contact = query(self.server, name, timeout=1)
                if contact is not None:  # registered; and listening (tools register before they listen)
                    with socket.create_connection((contact.host, contact.port), timeout=1):
                        return
            except (NameServerError, OSError):  # not up yet
                pass
            time.sleep(0.05)
        pytest.fail(f"{name} did not register with yarpserver within {timeout:g} s")

    def stop(self, proc: subprocess.Popen[bytes]) -> None:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)

    def close(self) -> None:
        for proc in reversed(self.procs):
            self.stop(proc)


@pytest.fixture(scope="module")
def netns() -> Iterator[None]:
    """Run this module's tests in a fresh network namespace with lo up; back to the original one after."""
    libc = ctypes.CDLL(None, use_errno=True)
    original = os.open("/proc/self/ns/net", os.O_RDONLY)
    if libc.unshare(CLONE_NEWNET) != 0:
        os.close(original)
        pytest.skip(f"yarp-real: cannot create a network namespace ({os.strerror(ctypes.get_errno())}; needs root)")
    try:
        ip = shutil.which("ip") or "/usr/sbin/ip"
        subprocess.run([ip, "link", "set", "lo", "up"], check=True, timeout=10)
        yield
    finally:
        libc.setns(original, CLONE_NEWNET)
        os.close(original)


@pytest.fixture(scope="module")
def real(netns: None, tmp_path_factory: pytest.TempPathFactory) -> Iterator[RealYarp]:
    """A real yarpserver (YARP 3.5.0) on a free port inside the namespace."""
    root = yarp_dir()
    if not (root / "bin" / "yarpserver").is_file() or not (root / "bin" / "yarp").is_file():
        pytest.skip(f"yarp-real: YARP {YARP_VERSION} is not built at {root} (run .ci/build-yarp)")
    y = RealYarp(root, tmp_path_factory.mktemp("yarp"))
    try:
        yield y
    finally:
        y.close()
