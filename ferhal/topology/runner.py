"""Run one node of a topology: child processes for the tools, threads for forwards and managers.

``ferhal run FILE --node NAME`` builds a :class:`NodeRunner` from the validated topology. Brokers
and mock devices start first (and are waited for), then the in-process parts (forwards, the
mirrored manager) on the node's own bus connection, then cameras, FER runners and drivers as
child processes of the same Python. A child that dies is restarted with backoff; the node's
status on ``ferhal/status/<node>`` says what is running and what failed.
"""

from __future__ import annotations

import logging
import os
import shlex
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ferhal.errors import ConfigError
from ferhal.protocol import State

from .model import Component, Node, Topology

log = logging.getLogger(__name__)

#: component kind -> the tool's entry point, run in a child process
ENTRY = {
    "broker": "ferhal.broker.cli:main",
    "mock": "ferhal.firmware_mocks.cli:main",
    "camera": "ferhal.fer.cam:main",
    "fer": "ferhal.fer.node:main",
    "driver": "ferhal.drive:main",
}
#: start order: what others depend on comes first
ORDER = ("broker", "mock", "forward", "manager", "camera", "fer", "driver")


def _child_node(node: str, comp: Component) -> str:
    base = f"{node}-{comp.kind}{comp.index + 1}"
    return base[:32]


def _flag_args(options: dict[str, Any]) -> list[str]:
    """Driver options as command-line flags: ``port = "x"`` -> ``--port x``; lists repeat values."""
    out: list[str] = []
    for key, value in options.items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + key.replace("_", "-"))
        elif isinstance(value, list):
            out += [flag, *[str(v) for v in value]]
        elif value is not None:
            out += [flag, str(value)]
    return out


def child_args(comp: Component, broker: str, node: str, quiet: bool) -> list[str]:
    """The command-line arguments of the tool that runs ``comp``."""
    o = comp.options
    q = ["-q"] if quiet else []
    if comp.kind == "broker":
        args = ["--host", o["host"], "--port", str(o["port"])]
        return args + (["--config", o["config"]] if o["config"] else []) + q
    if comp.kind == "mock":
        args = [o["device"]]
        if o["device"] == "icub-face":
            args += ["--link", o["link"] or f"/tmp/ferhal-{node}-icub-face"]
        else:
            args += ["--port", str(o["port"])]
        return args + (["--png-dir", o["png_dir"]] if o["png_dir"] else []) + q
    if comp.kind == "camera":
        size = f"{o['size'][0]}x{o['size'][1]}" if o["size"] else "native"
        args = [o["source"], "--broker", broker, "--camera", o["name"],
                "--topic", o["topic"] or f"ferhal/frames/{o['name']}", "--fps", f"{o['fps']:g}",
                "--size", size, "--encoding", o["format"], "--quality", str(o["quality"]),
                "--node", _child_node(node, comp), "--max-pixels", str(o["max_pixels"])]
        return args + (["--loop"] if o["loop"] else []) + q
    if comp.kind == "fer":
        return ["--broker", broker, "--model", o["model"], "--input", o["input"], "--output", o["output"],
                "--threads", str(o["threads"]), "--node", _child_node(node, comp),
                "--max-pixels", str(o["max_pixels"])] + q
    if comp.kind == "driver":
        args = [o["driver"], "--broker", broker, "--node", _child_node(node, comp)]
        if o["topic"]:
            args += ["--topic", o["topic"]]
        return args + _flag_args(o["options"] or {}) + q
    raise ConfigError(f"{comp.label}: {comp.kind} does not run as a child process")


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """Ask Linux to SIGTERM this child when the runner dies, even by SIGKILL (no orphans)."""
    try:
        import ctypes
        import signal as _signal

        ctypes.CDLL(None, use_errno=True).prctl(1, int(_signal.SIGTERM))  # PR_SET_PDEATHSIG
    except Exception:
        pass


def accepts(host: str, port: int) -> bool:
    """True if something accepts TCP connections on host:port now."""
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


@dataclass
class Child:
    """One supervised child process."""

    comp: Component
    argv: list[str]
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    started: float = 0.0
    backoff: float = 1.0
    next_start: float = 0.0
    exit_codes: list[int] = field(default_factory=list)

    @property
    def label(self) -> str:
        return self.comp.label


class NodeRunner:
    """Starts, watches and stops everything one node of a topology runs."""

    def __init__(self, topology: Topology, node: str, *, quiet: bool = False, ready_timeout: float = 30.0) -> None:
        self.topology = topology
        self.node: Node = topology.node(node)
        self.quiet = quiet
        self.ready_timeout = ready_timeout
        self.children: list[Child] = []
        self.services: list[Any] = []
        self.threads: list[threading.Thread] = []
        self.stop_event = threading.Event()
        self.bus: Any = None
        self._extra_buses: list[Any] = []

    # -- the plan ---------------------------------------------------------------------------

    def plan(self) -> list[str]:
        """One line per component, in start order: what would run, with its command line."""
        lines = []
        for kind in ORDER:
            for comp in self.node.of_kind(kind):
                if kind in ENTRY:
                    args = child_args(comp, self.topology.broker, self.node.name, self.quiet)
                    lines.append(f"{comp.label}: {ENTRY[kind]} {shlex.join(args)}")
                elif kind == "forward":
                    lines.append(f"{comp.label}: {comp['from']} -> {', '.join(comp['to'])}"
                                 + (f" on {comp['broker']}" if comp["broker"] else ""))
                else:
                    lines.append(f"{comp.label}: {comp['input']} -> {', '.join(comp['outputs'])}"
                                 f" (mirrored, publisher {comp['publisher'] or self.node.name})")
        return lines

    # -- starting ---------------------------------------------------------------------------

    def _spawn(self, child: Child) -> None:
        # -P: never put the working directory on sys.path (a checkout's ferhal/ folder is not the package)
        cmd = [sys.executable, "-P", "-m", "ferhal.topology.launch", ENTRY[child.comp.kind], *child.argv]
        log.debug("starting %s: %s", child.label, shlex.join(cmd))
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        child.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                                      preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        child.started = time.monotonic()

    def _wait_ready(self, child: Child) -> None:
        o = child.comp.options
        deadline = time.monotonic() + self.ready_timeout
        if child.comp.kind == "broker" or (child.comp.kind == "mock" and o["device"] == "pepper" and o["port"]):
            host = o.get("host") or "127.0.0.1"
            host = "127.0.0.1" if host in ("0.0.0.0", "") else host
            ready = lambda: accepts(host, int(o["port"]))  # noqa: E731
        elif child.comp.kind == "mock" and o["device"] == "icub-face":
            link = Path(o["link"] or f"/tmp/ferhal-{self.node.name}-icub-face")
            ready = link.exists
        else:
            return
        while not ready():
            if child.proc is not None and child.proc.poll() is not None:
                raise ConfigError(f"{child.label} exited with {child.proc.returncode} before it was ready")
            if time.monotonic() > deadline:
                raise ConfigError(f"{child.label} was not ready within {self.ready_timeout:g} s")
            time.sleep(0.05)

    def start(self) -> None:
        """Start every component of the node, in dependency order."""
        import ferhal

        for kind in ("broker", "mock"):
            for comp in self.node.of_kind(kind):
                child = Child(comp, child_args(comp, self.topology.broker, self.node.name, self.quiet))
                self.children.append(child)
                self._spawn(child)
                self._wait_ready(child)
        self.bus = ferhal.connect(self.topology.broker, node=self.node.name, timeout=self.ready_timeout)
        self.bus.set_status(State.ONLINE, "starting")
        self._start_forwards()
        self._start_managers()
        for kind in ("camera", "fer", "driver"):
            for comp in self.node.of_kind(kind):
                child = Child(comp, child_args(comp, self.topology.broker, self.node.name, self.quiet))
                self.children.append(child)
                self._spawn(child)
        self._report()

    def _start_forwards(self) -> None:
        import ferhal
        from ferhal.fer.images import set_opencv_budget

        forwards = self.node.of_kind("forward")
        if forwards:  # OpenCV reads its limit once, at import: the largest budget of this process's forwards
            set_opencv_budget(max(c["max_pixels"] for c in forwards))
        from .forward import Forward

        for comp in forwards:
            out_bus = None
            if comp["broker"] and comp["broker"] != self.topology.broker:
                out_bus = ferhal.connect(comp["broker"], timeout=self.ready_timeout)
                self._extra_buses.append(out_bus)
            fwd = Forward(self.bus, comp["from"], comp["to"], out_bus=out_bus, resize=comp["resize"],
                          encoding=comp["encoding"], quality=comp["quality"], max_rate=comp["max_rate"],
                          label=comp.label, max_pixels=comp["max_pixels"])
            self.services.append(fwd.start())

    def _start_managers(self) -> None:
        from .manager import ExpressionManager

        for comp in self.node.of_kind("manager"):
            mgr = ExpressionManager(
                self.bus, self.node.name, input=comp["input"], outputs=comp["outputs"], window=comp["window"],
                min_count=comp["min_count"], fallback=comp["fallback"], publisher=comp["publisher"] or None,
                namespace=f"ferhal/mirror/{self.topology.name}",
            )
            if not mgr.computes:
                mgr.mirror.listen("decide")
            t = threading.Thread(target=mgr.run, args=(self.stop_event,), name=comp.label, daemon=True)
            t.start()
            self.services.append(mgr)
            self.threads.append(t)

    # -- watching ---------------------------------------------------------------------------

    def _report(self, problem: str = "") -> None:
        running = sum(1 for c in self.children if c.proc is not None and c.proc.poll() is None)
        detail = (f"{running} process(es), {len(self.services)} in-process part(s)"
                  + (f"; {problem}" if problem else ""))
        if self.bus is not None:
            self.bus.set_status(State.FAULT if problem else State.ONLINE, detail[:256])

    def poll(self) -> None:
        """Restart children that died (with backoff); called periodically by :meth:`run`."""
        now = time.monotonic()
        for child in self.children:
            if child.proc is None:
                if now >= child.next_start:
                    log.info("restarting %s (restart %d)", child.label, child.restarts)
                    self._spawn(child)
                    self._report()
                continue
            rc = child.proc.poll()
            if rc is None:
                if now - child.started > 60:
                    child.backoff = 1.0
                continue
            child.exit_codes.append(rc)
            child.proc = None
            child.restarts += 1
            child.next_start = now + child.backoff
            problem = f"{child.label} exited with {rc}, restarting in {child.backoff:g} s"
            log.warning("%s", problem)
            child.backoff = min(child.backoff * 2, 30.0)
            self._report(problem)

    def run(self, seconds: float | None = None) -> int:
        """Start, supervise until stopped (or for ``seconds``), then stop; 0 on a clean stop."""
        try:
            self.start()
        except Exception:
            self.stop()
            raise
        end = None if seconds is None else time.monotonic() + seconds
        while not self.stop_event.wait(0.2):
            self.poll()
            if end is not None and time.monotonic() >= end:
                break
        self.stop()
        return 0

    # -- stopping ---------------------------------------------------------------------------

    def stop(self) -> None:
        """Stop everything: in-process parts, then children (SIGTERM, then SIGKILL after 5 s)."""
        self.stop_event.set()
        for svc in self.services:
            if hasattr(svc, "stop"):
                svc.stop()
        for t in self.threads:
            t.join(timeout=2)
        # our own bus goes before the children: one of them may be the broker
        if self.bus is not None:
            try:
                self.bus.set_status(State.OFFLINE, "stopped")
            except Exception as exc:
                log.debug("offline status not sent: %s", exc)
            self.bus.close()
            self.bus = None
        for b in self._extra_buses:
            b.close()
        self._extra_buses.clear()
        for child in reversed(self.children):
            if child.proc is not None and child.proc.poll() is None:
                child.proc.terminate()
        deadline = time.monotonic() + 5
        for child in reversed(self.children):
            if child.proc is None:
                continue
            try:
                child.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on SIGTERM; killing it", child.label)
                child.proc.kill()
                child.proc.wait(timeout=5)
