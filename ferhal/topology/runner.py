"""Run one node of a topology: child processes for the tools, threads for forwards and managers.

``ferhal run FILE --node NAME`` builds a :class:`NodeRunner` from the validated topology. Brokers
and mock devices start first (and are waited for), then the in-process parts (forwards, the
mirrored manager) on the node's own bus connection, then cameras, FER runners and drivers as
child processes of the same Python. A child that exits 1 (a runtime failure) is restarted with
backoff; one that exits 2 (a usage or configuration error) is reported once and stops the node
with exit 2. The node's status on ``ferhal/status/<node>`` says what is running and what failed.
Stopping goes the other way: tools first, then mocks, then the broker.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ferhal.drivers import DriverPlugin
from ferhal.errors import ConfigError
from ferhal.protocol import State

from .model import Component, Node, Topology
from .text import escape, shell_join

log = logging.getLogger(__name__)

#: component kind -> the tool's entry point, run in a child process
ENTRY = {
    "broker": "ferhal.broker.cli:main",
    "mock": "ferhal.firmware_mocks.cli:main",
    "camera": "ferhal.fer.cam:main",
    "fer": "ferhal.fer.node:main",
    "driver": "ferhal.drive:main",
}
#: component kind -> the console script a user would type for the same tool (pyproject.toml)
SCRIPT = {
    "broker": "ferhal-broker",
    "mock": "ferhal-mock",
    "camera": "ferhal-cam",
    "fer": "ferhal-fer",
    "driver": "ferhal-drive",
}
#: start order: what others depend on comes first
ORDER = ("broker", "mock", "forward", "yarp-forward", "manager", "camera", "fer", "driver")
#: stop order, in stages: what uses a service stops before the service
STOP_STAGES = (("driver", "fer", "camera"), ("mock",), ("broker",))
#: exit status of a usage or configuration error: never restarted (DECISIONS, "Processes, exits, waiting")
EXIT_CONFIG = 2
#: a child's output is relayed in pieces of at most this many bytes (a longer line is split, never buffered whole)
MAX_LINE = 16384


def _child_node(node: str, comp: Component) -> str:
    base = f"{node}-{comp.kind}{comp.index + 1}"
    return base[:32]


def child_args(comp: Component, broker: str, node: str, quiet: bool,
               allow_port_schemes: tuple[str, ...] = ()) -> list[str]:
    """The command-line arguments of the tool that runs ``comp``.

    Every value from the file is joined to its flag (``--model=X``) and positional arguments come
    after ``--``, so no value can be read as another flag. A driver's options are checked against
    its plugin's declared options first (:meth:`~ferhal.drivers.DriverPlugin.check_options`).
    """
    o = comp.options
    q = ["-q"] if quiet else []
    if comp.kind == "broker":
        args = [f"--host={o['host']}", f"--port={o['port']}"]
        return args + ([f"--config={o['config']}"] if o["config"] else []) + q
    if comp.kind == "mock":  # the device is a subcommand from a fixed list (schema.toml), never a file value
        args = [o["device"]]
        if o["device"] == "icub-face":
            args += [f"--link={o['link'] or f'/tmp/ferhal-{node}-icub-face'}"]
        else:
            args += [f"--port={o['port']}"]
        return args + ([f"--png-dir={o['png_dir']}"] if o["png_dir"] else []) + q
    if comp.kind == "camera":
        size = f"{o['size'][0]}x{o['size'][1]}" if o["size"] else "native"
        args = [f"--broker={broker}", f"--camera={o['name']}",
                f"--topic={o['topic'] or 'ferhal/frames/' + o['name']}", f"--fps={o['fps']:g}",
                f"--size={size}", f"--encoding={o['format']}", f"--quality={o['quality']}",
                f"--node={_child_node(node, comp)}", f"--max-pixels={o['max_pixels']}", "--wait"]
        return args + (["--loop"] if o["loop"] else []) + q + ["--", o["source"]]
    if comp.kind == "fer":
        return [f"--broker={broker}", f"--model={o['model']}", f"--input={o['input']}", f"--output={o['output']}",
                f"--threads={o['threads']}", f"--detector={o['detector']}", f"--track={o['track']}",
                f"--node={_child_node(node, comp)}", f"--max-pixels={o['max_pixels']}", "--wait"] + q
    if comp.kind == "driver":
        plugin = driver_plugin(comp)
        args = [f"--broker={broker}", f"--node={_child_node(node, comp)}", "--wait"]
        if o["topic"]:
            args += [f"--topic={o['topic']}"]
        options = plugin.option_args(o["options"] or {}, allow_port_schemes)
        return args + options + q + ["--", o["driver"]]
    raise ConfigError(f"{comp.label}: {comp.kind} does not run as a child process")


def driver_plugin(comp: Component) -> type[DriverPlugin]:
    """The plugin class of a driver component: its name checked against the installed entry points."""
    from ferhal.drivers import available_drivers, load_plugin

    name = comp["driver"]
    if name not in available_drivers():
        known = ", ".join(sorted(available_drivers())) or "none"
        raise ConfigError(f"{comp.label}: driver = {name!r}: no such driver installed; the drivers are {known}")
    try:
        return load_plugin(name)
    except Exception as exc:  # a broken entry point: the name is there, the class is not
        raise ConfigError(f"{comp.label}: driver = {name!r} cannot be loaded: {exc}") from None


def check_driver(comp: Component, allow_port_schemes: tuple[str, ...] = ()) -> None:
    """A driver component's name and options, checked as its plugin declares them (ConfigError otherwise)."""
    plugin = driver_plugin(comp)
    plugin.check_options(comp["options"] or {}, allow_port_schemes, where=f"{comp.label}: options")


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


def listens(pid: int, port: int) -> bool | None:
    """True if process ``pid`` holds a listening TCP socket on ``port``; None where /proc cannot tell.

    A broker child is ready when *it* listens: a connection test alone would take a foreign
    listener on the same port (another broker) for ours and attach the whole node to it.
    """
    tables = [Path("/proc/net/tcp"), Path("/proc/net/tcp6")]
    if not tables[0].exists():
        return None
    inodes: set[str] = set()
    for table in tables:
        try:
            rows = table.read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if len(f) > 9 and f[3] == "0A" and int(f[1].rsplit(":", 1)[1], 16) == port:  # 0A: LISTEN
                inodes.add(f[9])
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return False
    for fd in fds:
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:[") and target[8:-1] in inodes:
            return True
    return False


class ChildConfigError(ConfigError):
    """A child exited with a usage or configuration error (exit 2): it is not restarted."""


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
    relays: list[threading.Thread] = field(default_factory=list)

    @property
    def label(self) -> str:
        return self.comp.label


def _relay(stream: Any, out: Any) -> None:
    """Copy a child's output to ``out`` line by line with non-printable characters escaped.

    The children print what a topology file gave them (ports, topics, sources); relayed this way a
    value with an escape sequence or a carriage return cannot rewrite the runner's terminal.
    """
    try:
        for raw in iter(lambda: stream.readline(MAX_LINE), b""):
            text = escape(raw.decode("utf-8", "backslashreplace").removesuffix("\n"))
            try:
                out.write(text + "\n")
                out.flush()
            except (OSError, ValueError):  # our own stream is gone: keep draining, so the child never blocks
                pass
    finally:
        stream.close()


def _fatal(child: Child, rc: int, node: str) -> str:
    return (f"{child.label} ({SCRIPT[child.comp.kind]}) exited with {rc}, a usage or configuration error "
            f"(its own message is above): not restarted; stopping node {node}")


class NodeRunner:
    """Starts, watches and stops everything one node of a topology runs."""

    def __init__(self, topology: Topology, node: str, *, quiet: bool = False, ready_timeout: float = 30.0,
                 allow_port_schemes: tuple[str, ...] = ()) -> None:
        self.topology = topology
        self.node: Node = topology.node(node)
        self.quiet = quiet
        self.ready_timeout = ready_timeout
        self.allow_port_schemes = tuple(allow_port_schemes)
        self.children: list[Child] = []
        self.services: list[Any] = []
        self.threads: list[threading.Thread] = []
        self.stop_event = threading.Event()
        #: the signal children are stopped with: the one the runner got (SIGINT for Ctrl-C), else SIGTERM
        self.stop_signal: int = signal.SIGTERM
        #: why the node stopped on its own (a child's configuration error); "" otherwise
        self.fatal = ""
        self.bus: Any = None
        self._extra_buses: list[Any] = []
        self.check()

    def check(self) -> None:
        """What cannot be checked from the file alone: driver names and options against the installed plugins."""
        for comp in self.node.of_kind("driver"):
            check_driver(comp, self.allow_port_schemes)

    def _args(self, comp: Component) -> list[str]:
        return child_args(comp, self.topology.broker, self.node.name, self.quiet, self.allow_port_schemes)

    # -- the plan ---------------------------------------------------------------------------

    def plan(self) -> list[str]:
        """One line per component, in start order: what would run, as a command line a user can paste."""
        from ferhal.bus.url import _redacted

        lines = []
        for kind in ORDER:
            for comp in self.node.of_kind(kind):
                if kind in ENTRY:
                    args = [str(_redacted(a)) if a.startswith("--broker=") else a for a in self._args(comp)]
                    lines.append(f"{comp.label}: {shell_join([SCRIPT[kind], *args])}")
                elif kind == "yarp-forward":
                    way = f"{comp['topic']} -> YARP {comp['port']}" if comp["direction"] == "to-yarp" else \
                        f"YARP {comp['port']} -> {comp['topic']}"
                    lines.append(escape(f"{comp.label}: {way}"
                                        + (f" (name server {comp['yarp_server']})" if comp["yarp_server"] else "")))
                elif kind == "forward":
                    to = _redacted(comp["broker"]) if comp["broker"] else ""
                    lines.append(escape(f"{comp.label}: {comp['from']} -> {', '.join(comp['to'])}"
                                        + (f" on {to}" if to else "")))
                else:
                    outputs = ", ".join(comp["outputs"]) or "(no outputs)"
                    lines.append(escape(f"{comp.label}: {comp['input']} -> {outputs}"
                                        f" (mirrored, publisher {comp['publisher'] or self.node.name})"))
        return lines

    # -- starting ---------------------------------------------------------------------------

    def _spawn(self, child: Child) -> None:
        # -P: never put the working directory on sys.path (a checkout's ferhal/ folder is not the package)
        cmd = [sys.executable, "-P", "-m", "ferhal.topology.launch", ENTRY[child.comp.kind], *child.argv]
        log.debug("starting %s: %s", child.label, shell_join([SCRIPT[child.comp.kind], *child.argv]))
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        child.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      env=env, start_new_session=True,
                                      preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        child.started = time.monotonic()
        child.relays = [
            threading.Thread(target=_relay, args=(stream, out), name=f"{child.label} {name}", daemon=True)
            for stream, out, name in ((child.proc.stdout, sys.stdout, "stdout"), (child.proc.stderr, sys.stderr,
                                                                                   "stderr"))
        ]
        for t in child.relays:
            t.start()

    def _wait_ready(self, child: Child) -> None:
        o = child.comp.options
        deadline = time.monotonic() + self.ready_timeout
        proc = child.proc
        assert proc is not None
        if child.comp.kind == "broker" or (child.comp.kind == "mock" and o["device"] == "pepper" and o["port"]):
            host = o.get("host") or "127.0.0.1"
            host = "127.0.0.1" if host in ("0.0.0.0", "") else host
            port = int(o["port"])

            def ready() -> bool:
                own = listens(proc.pid, port)
                return accepts(host, port) if own is None else own
        elif child.comp.kind == "mock" and o["device"] == "icub-face":
            link = Path(o["link"] or f"/tmp/ferhal-{self.node.name}-icub-face")
            ready = link.exists
        else:
            return
        while not ready():
            rc = proc.poll()
            if rc == EXIT_CONFIG:
                raise ChildConfigError(_fatal(child, rc, self.node.name))
            if rc is not None:
                raise ConfigError(f"{child.label} exited with {rc} before it was ready")
            if time.monotonic() > deadline:
                raise ConfigError(f"{child.label} was not ready within {self.ready_timeout:g} s")
            time.sleep(0.05)

    def start(self) -> None:
        """Start every component of the node, in dependency order."""
        import ferhal

        for kind in ("broker", "mock"):
            for comp in self.node.of_kind(kind):
                child = Child(comp, self._args(comp))
                self.children.append(child)
                self._spawn(child)
                self._wait_ready(child)
        self.bus = ferhal.connect(self.topology.broker, node=self.node.name, timeout=self.ready_timeout)
        self.bus.set_status(State.ONLINE, "starting")
        self._start_forwards()
        self._start_yarp_forwards()
        self._start_managers()
        for kind in ("camera", "fer", "driver"):
            for comp in self.node.of_kind(kind):
                child = Child(comp, self._args(comp))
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

    def _start_yarp_forwards(self) -> None:
        from .yarp_forward import YarpForward

        for comp in self.node.of_kind("yarp-forward"):
            fwd = YarpForward(self.bus, direction=comp["direction"], topic=comp["topic"], port=comp["port"],
                              yarp_server=comp["yarp_server"], source=comp["source"], label=comp.label)
            self.services.append(fwd.start())

    def _start_managers(self) -> None:
        from .manager import ExpressionManager

        for comp in self.node.of_kind("manager"):
            mgr = ExpressionManager(
                self.bus, self.node.name, input=comp["input"], outputs=comp["outputs"], window=comp["window"],
                min_count=comp["min_count"], fallback=comp["fallback"], publisher=comp["publisher"] or None,
                namespace=f"ferhal/mirror/{self.topology.name}", repeat=comp["repeat"],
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
            self.bus.set_status(State.FAULT if problem else State.ONLINE, escape(detail)[:256])

    def poll(self) -> None:
        """Restart children that failed (exit 1, with backoff); stop the node when one exits 2.

        Called periodically by :meth:`run`. A usage or configuration error does not go away by
        trying again, so it is reported once (:attr:`fatal`) and the node stops.
        """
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
            if rc == EXIT_CONFIG:
                self.fatal = _fatal(child, rc, self.node.name)
                self._report(f"{child.label} exited with {rc} (configuration error)")
                self.stop_event.set()
                return
            child.proc = None
            child.restarts += 1
            child.next_start = now + child.backoff
            problem = f"{child.label} exited with {rc}, restarting in {child.backoff:g} s"
            log.warning("%s", problem)
            child.backoff = min(child.backoff * 2, 30.0)
            self._report(problem)

    def run(self, seconds: float | None = None) -> int:
        """Start, supervise until stopped (or for ``seconds``), then stop.

        0 on a clean stop; 2 when a child exited with a configuration error (:attr:`fatal` says which).
        """
        try:
            self.start()
        except ChildConfigError as exc:
            self.fatal = str(exc)
            self.stop()
            return EXIT_CONFIG
        except Exception:
            self.stop()
            raise
        end = None if seconds is None else time.monotonic() + seconds
        while not self.stop_event.wait(0.2):
            self.poll()
            if end is not None and time.monotonic() >= end:
                break
        self.stop()
        return EXIT_CONFIG if self.fatal else 0

    # -- stopping ---------------------------------------------------------------------------

    def _stop_children(self, kinds: tuple[str, ...]) -> None:
        """Stop the children of these kinds (``stop_signal``, then SIGKILL after 5 s) and wait for them."""
        group = [c for c in reversed(self.children) if c.comp.kind in kinds and c.proc is not None]
        for child in group:
            if child.proc is not None and child.proc.poll() is None:
                child.proc.send_signal(self.stop_signal)
        deadline = time.monotonic() + 5
        for child in group:
            assert child.proc is not None
            try:
                child.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on %s; killing it", child.label, signal.Signals(self.stop_signal).name)
                child.proc.kill()
                child.proc.wait(timeout=5)
            for t in child.relays:  # its last lines are out before the next stage stops
                t.join(timeout=2)

    def stop(self) -> None:
        """Stop everything, users before what they use: in-process parts and tools, then mocks, then the broker.

        So a clean stop logs no "lost" warnings: no driver sees its device or broker vanish first.
        """
        self.stop_event.set()
        for svc in self.services:
            if hasattr(svc, "stop"):
                svc.stop()
        for t in self.threads:
            t.join(timeout=2)
        self._stop_children(STOP_STAGES[0])
        # our own bus goes after the tools and before the broker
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
        for stage in STOP_STAGES[1:]:
            self._stop_children(stage)
