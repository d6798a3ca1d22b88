"""The lab example across five namespace hosts: start, observe, break and repair it (helpers for the tests).

Each machine of examples/icub-pepper-lab.toml is a network namespace on 10.77.0.0/24 and runs
``ferhal run FILE --node NAME`` as it would on its own computer. The broker runs on pc-a
(10.77.0.1); the iCub face-board mock is a pty (no network: the board is on pc-icub's USB), the
NAOqi mock runs on pc-pepper, and an extra host ``obs`` watches the bus with ``ferhal-echo --json``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from netns import Lab, ns_pids

from ferhal.firmware_mocks.icub_face import IcubFaceMock

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "icub-pepper-lab.toml"
HOSTS = {"pc-a": "10.77.0.1", "s-1": "10.77.0.2", "pc-icub": "10.77.0.3", "pc-pepper": "10.77.0.4",
         "pc-webcam": "10.77.0.5", "obs": "10.77.0.9"}
NODES = ("pc-a", "s-1", "pc-icub", "pc-pepper", "pc-webcam")
BROKER = "mqtt://10.77.0.1:1883"
NAOQI_PORT = 9559
#: the broker on pc-a's address: the only addition to the example (which leaves the broker to the site)
BROKER_SECTION = '\n[[nodes.pc-a.broker]]\nhost = "10.77.0.1"\nport = 1883\n'
#: face-board mouth codes (docs/HARDWARE.md §2, the default mapping): happy and neutral
HAPPY_MOUTH, NEUTRAL_MOUTH = 0x0B, 0x08
#: the offline status state, as ferhal-echo --json names it (docs/PROTOCOL.md: state 0)
OFFLINE = "offline"


def poll(cond: Any, timeout: float, what: str, step: float = 0.05) -> float:
    """Wait until ``cond()`` is true; the seconds it took. Fails the test after ``timeout`` seconds."""
    start = time.monotonic()
    while not cond():
        if time.monotonic() - start > timeout:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(step)
    return time.monotonic() - start


class Observer:
    """The bus as seen from host ``obs``: every status and expression, decoded, read from ferhal-echo's file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pos = 0
        self.lines: list[dict[str, Any]] = []

    def read(self) -> list[dict[str, Any]]:
        try:
            with open(self.path, "rb") as f:
                f.seek(self._pos)
                data = f.read()
        except FileNotFoundError:
            return self.lines
        end = data.rfind(b"\n") + 1
        self._pos += end
        for raw in data[:end].splitlines():
            try:
                self.lines.append({"t": time.monotonic(), **json.loads(raw)})
            except ValueError:
                continue
        return self.lines

    def latest(self, topic: str) -> dict[str, Any] | None:
        found = [m for m in self.read() if m.get("topic") == topic]
        return found[-1] if found else None

    def since(self, t: float) -> list[dict[str, Any]]:
        return [m for m in self.read() if m["t"] >= t]


class LabRun:
    """The five machines running the lab example; the test process plays the iCub's face board."""

    def __init__(self, lab: Lab, folder: Path, scenes: dict[str, Path], host_of: dict[str, str] | None = None,
                 on_change: Any = None, brokers: dict[str, str] | None = None, own_broker: bool = True) -> None:
        self.lab = lab
        #: which namespace each machine's processes run in (the bench's one-host peer puts them all in one)
        self.host_of = host_of or {}
        #: the broker URL each host's nodes use (default BROKER); ``own_broker=False``: pc-a runs no broker
        self.brokers = brokers or {}
        self.own_broker = own_broker
        self.folder = folder
        self.topology = folder / "lab.toml"
        broker = BROKER_SECTION if own_broker else ""
        if own_broker:  # DECISIONS: [persistence] mode = "sync" writes retained messages through
            (folder / "broker.toml").write_text(f'[persistence]\npath = "{folder / "broker-data"}"\nmode = "sync"\n')
            broker += f'config = "{folder / "broker.toml"}"\n'
        self.topology.write_text(EXAMPLE.read_text() + broker)
        self.scenes = scenes
        self.webcam = folder / "webcam"  # a folder of one image, replaced to change what the camera sees
        self.webcam.mkdir()
        self.pepper_cam = folder / "pepper-cam"
        self.pepper_cam.mkdir()
        shutil.copy(scenes["neutral"], self.pepper_cam / "scene.png")
        self.show("happy")
        self.icub = IcubFaceMock(link=folder / "ttyICUB", on_change=on_change).start()
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.restarts: dict[str, int] = {}
        self.cam_source = "webcam"
        self.obs = Observer(folder / "obs.log")

    def show(self, face: str) -> None:
        """Put ``face``'s photo in front of the webcam (atomically: the camera re-reads the file each frame)."""
        tmp = self.webcam / ".next.png"
        shutil.copy(self.scenes[face], tmp)
        os.replace(tmp, self.webcam / "scene.png")

    def sets(self, host: str = "pc-a") -> list[str]:
        values = {"broker": self.brokers.get(host, BROKER), "cam_source": self.cam_source, "webcam": str(self.webcam),
                  "pepper_camera": str(self.pepper_cam), "icub_port": str(self.folder / "ttyICUB"),
                  "pepper_url": f"tcp://127.0.0.1:{NAOQI_PORT}"}
        return [a for k, v in values.items() for a in ("--set", f"{k}={v}")]

    def _spawn(self, key: str, host: str, argv: list[str]) -> None:
        log = open(self.folder / f"{key}.log", "ab")
        self.procs[key] = subprocess.Popen(self.lab.cmd(self.host_of.get(host, host), argv), stdout=log,
                                           stderr=subprocess.STDOUT, cwd=self.folder)
        log.close()

    def start_node(self, node: str) -> None:
        self._spawn(node, node, [sys.executable, "-m", "ferhal.cli", "run", str(self.topology), "--node", node,
                                 *self.sets(node)])

    def start(self) -> None:
        self._spawn("naoqi", "pc-pepper", [sys.executable, "-m", "ferhal.firmware_mocks.cli", "pepper",
                                           f"--port={NAOQI_PORT}", "-v"])
        self.start_node("pc-a")
        if self.own_broker:
            poll(self.broker_up, 30, "the broker on pc-a", step=0.3)
        self.watch("obs", self.brokers.get("obs", BROKER))
        for node in NODES[1:]:
            self.start_node(node)

    def watch(self, key: str, url: str) -> Observer:
        """Start a ``ferhal-echo --json`` of statuses and expressions on host ``obs``, connected to ``url``."""
        self._spawn(key, "obs", [sys.executable, "-m", "ferhal.echo", f"--broker={url}", "--json",
                                 "ferhal/status/#", "ferhal/expressions/#"])
        return self.obs if key == "obs" else Observer(self.folder / f"{key}.log")

    def broker_up(self) -> bool:
        """True once the broker on pc-a accepts connections (seen from ``obs``)."""
        return self.lab.reachable(self.host_of.get("obs", "obs"), HOSTS["pc-a"], 1883)

    def kill_host(self, host: str) -> None:
        """Pull the plug: every process of ``host`` dies at once (SIGKILL)."""
        from netns import kill_ns_processes

        kill_ns_processes(self.lab.ns(host))
        for key, p in self.procs.items():
            if key == host:
                p.wait(timeout=10)

    def broker_pid(self, default: int | None = None) -> int:
        """The pid of the broker process on pc-a (a child of its ``ferhal run``), or ``default`` if none runs."""
        for pid in ns_pids(self.lab.ns("pc-a")):
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
            except OSError:
                continue
            if b"ferhal.broker.cli:main" in cmdline:
                return pid
        if default is None:
            pytest.fail("no broker process runs on pc-a")
        return default

    def retained(self, topic: str, url: str | None = None) -> dict[str, Any] | None:
        """What a new subscriber on ``obs`` (to ``url``) gets for ``topic`` at once (the retained message), or None."""
        try:
            argv = [sys.executable, "-m", "ferhal.echo", f"--broker={url or BROKER}", "--json", "--count=1", topic]
            r = subprocess.run(self.lab.cmd(self.host_of.get("obs", "obs"), argv),
                               capture_output=True, text=True, timeout=15)
        except subprocess.TimeoutExpired:  # nothing retained: echo waits for live traffic
            return None
        for line in r.stdout.splitlines():
            msg = json.loads(line)
            return msg if msg.get("retained") else None
        return None

    def fades(self, colour: int) -> int:
        """How many ``fadeRGB("FaceLeds", colour, ...)`` calls the NAOqi mock logged."""
        text = (self.folder / "naoqi.log").read_text(errors="replace")
        return text.count(f"fadeRGB('FaceLeds', {colour}, ")

    def statuses(self, obs: Observer | None = None) -> dict[str, dict[str, Any]]:
        """The last status of every node the observer (default ``obs``) saw."""
        out: dict[str, dict[str, Any]] = {}
        for m in (obs or self.obs).read():
            if m.get("topic", "").startswith("ferhal/status/"):
                out[m["topic"][len("ferhal/status/"):]] = m
        return out

    def dead(self) -> list[str]:
        """The processes that exited by themselves, with their exit codes."""
        return [f"{k} (exit {p.returncode})" for k, p in self.procs.items() if p.poll() is not None]

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        self.icub.close()

    def tail(self, key: str, n: int = 2000) -> str:
        path = self.folder / f"{key}.log"
        return path.read_text(errors="replace")[-n:] if path.exists() else ""
