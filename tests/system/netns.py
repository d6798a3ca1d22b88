"""Machines for tests: one Linux network namespace per host, joined by a bridge in a "switch" namespace.

Every name a run creates starts with ``ferhal-<pid>-`` (namespaces) or ``fh<pid>`` (links), so a
run never touches another's, and a later run can sweep what a killed one left (its pid is gone).
The bridge lives in its own namespace too: the machine's own namespace gets no interface and no
address, and deleting the namespaces removes every veth and the bridge with them.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

#: every namespace of a run is named PREFIX<pid>-<host>
PREFIX = "ferhal-"
_NAME = re.compile(r"^ferhal-(\d+)-[a-z0-9-]+$")
NETNS_DIR = Path("/var/run/netns")


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run ``ip ARGS`` (bounded: 20 s); CalledProcessError with its stderr when ``check`` and it fails."""
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


def namespaces() -> list[str]:
    """The names of all network namespaces ``ip netns`` knows."""
    out = ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def ns_pids(ns: str) -> list[int]:
    """The processes running in namespace ``ns``."""
    out = ip("netns", "pids", ns, check=False).stdout
    return [int(p) for p in out.split() if p.isdigit()]


def kill_ns_processes(ns: str, sig: int = signal.SIGKILL) -> None:
    """Send ``sig`` to every process inside ``ns`` (they are this run's: the namespace is)."""
    for pid in ns_pids(ns):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            pass


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale() -> list[str]:
    """Delete the namespaces (and their processes) of earlier runs whose pytest is gone; returns their names."""
    gone = []
    for ns in namespaces():
        m = _NAME.match(ns)
        if m and not _pid_alive(int(m.group(1))):
            kill_ns_processes(ns)
            ip("netns", "delete", ns, check=False)
            gone.append(ns)
    return gone


def can_make_namespaces() -> str | None:
    """None when this process may create network namespaces, else why not (one line)."""
    if os.geteuid() != 0:
        return "network namespaces need root (run the tests as root, as CI does)"
    probe = f"{PREFIX}{os.getpid()}-probe"
    try:
        ip("netns", "add", probe)
    except FileNotFoundError:
        return "the ip command (iproute2) is not installed"
    except subprocess.CalledProcessError as exc:
        return f"this machine forbids network namespaces: ip netns add: {exc.stderr.strip()}"
    ip("netns", "delete", probe, check=False)
    return None


@dataclass
class Lab:
    """Hosts on one /24, each in its own namespace, plugged into one bridge (the switch)."""

    hosts: dict[str, str]  # host name -> its address (without the prefix length)
    name: str = "lab"  # several labs of one run differ by name (its first letter names their switch ports)
    tag: str = field(default_factory=lambda: str(os.getpid()))
    created: list[str] = field(default_factory=list)

    def ns(self, host: str) -> str:
        """The namespace name of ``host``."""
        return f"{PREFIX}{self.tag}-{host}"

    @property
    def switch(self) -> str:
        return f"{PREFIX}{self.tag}-{self.name}-switch"

    def port(self, host: str) -> str:
        """The switch-side veth of ``host`` (at most 15 characters, as Linux wants)."""
        return f"fh{self.tag}{self.name[0]}{list(self.hosts).index(host)}"

    def create(self) -> Lab:
        """Make the switch, then each host with ``lo`` up, ``eth0`` addressed and plugged in."""
        ip("netns", "add", self.switch)
        self.created.append(self.switch)
        sw = ("-n", self.switch)
        ip(*sw, "link", "add", "br0", "type", "bridge")
        ip(*sw, "link", "set", "br0", "up")
        for host, addr in self.hosts.items():
            ns = self.ns(host)
            ip("netns", "add", ns)
            self.created.append(ns)
            port = self.port(host)
            ip(*sw, "link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns)
            ip(*sw, "link", "set", port, "master", "br0", "up")
            ip("-n", ns, "link", "set", "lo", "up")
            ip("-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
        return self

    def link(self, host: str, up: bool) -> None:
        """Unplug (``up=False``) or plug back ``host``'s cable at the switch."""
        ip("-n", self.switch, "link", "set", self.port(host), "up" if up else "down")

    def cmd(self, host: str, argv: list[str]) -> list[str]:
        """``argv`` to run inside ``host``'s namespace."""
        return ["ip", "netns", "exec", self.ns(host), *argv]

    def reachable(self, src: str, addr: str, port: int) -> bool:
        """True if something on ``addr:port`` accepts TCP connections seen from ``src``."""
        probe = f"import socket; socket.create_connection(({addr!r}, {port}), timeout=1).close()"
        import sys

        r = subprocess.run(self.cmd(src, [sys.executable, "-c", probe]), capture_output=True, timeout=10)
        return r.returncode == 0

    def destroy(self) -> None:
        """Kill every process left in the namespaces, then delete them (veths and bridge go with them)."""
        for ns in reversed(self.created):
            kill_ns_processes(ns)
        deadline = time.monotonic() + 5
        while any(ns_pids(ns) for ns in self.created) and time.monotonic() < deadline:
            time.sleep(0.05)
        for ns in reversed(self.created):
            ip("netns", "delete", ns, check=False)
        self.created.clear()
