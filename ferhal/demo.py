"""``ferhal demo``: the whole scenario on one machine, with no hardware.

It runs the broker (on ``--port``, default any free port), and as ``ferhal run`` would on separate
machines a camera over the bundled public-domain face photographs (or ``--source``), the FER runner,
the mirrored manager on the nodes PC:A, PC:ICUB and PC:PEPPER, the iCub driver on a face-board mock
(a real pty) and the Pepper driver on a NAOqi mock (real libqi on loopback). It shows a live table,
writes the mocks' pictures and every node's log (``OUT/logs/``), and ends with a summary (also in
``OUT/summary.json``). A component that fails is named at once, with why, and the exit is non-zero.
"""

from __future__ import annotations

import argparse
import asyncio
import errno
import json
import logging
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

from ferhal.clihelp import finish
from ferhal.errors import ConfigError, FerhalError
from ferhal.outdir import open_log, prepare_dir, remove_matching, write_file
from ferhal.protocol import Expression, ExpressionMessage, StatusMessage, now_us

log = logging.getLogger("ferhal.demo")

NODES = ("pc-a", "s-1", "pc-icub", "pc-pepper", "pc-webcam")
ROBOTS = ("icub", "pepper")
PHOTOS = ("astronaut.png", "grace_hopper.jpg")
#: what a run writes into OUT (and removes at its start, so runs never mix); logs go to OUT/logs/
OUT_FILES = ("summary.json", "icub-*.png", "pepper-*.png", "pepper.png", ".*.tmp", "session.mcap")
#: seconds the camera has to deliver its first frame before the demo says it failed
FIRST_FRAME_TIMEOUT = 45.0


def percentile(sorted_values: list[float], q: float) -> float:
    """The q-th percentile (nearest rank) of already sorted values."""
    k = max(0, min(len(sorted_values) - 1, round(q / 100 * len(sorted_values) + 0.5) - 1))
    return sorted_values[k]


# --------------------------------------------------------------------------- the scenes

def prepare_scenes(folder: Path, fps: float, hold: float) -> list[str]:
    """Frames for the camera: each bundled photo framed 4:3 around its face, held ``hold`` seconds.

    The face is found with the FER runner's own detector, and the photo is cut to 2.5 face widths,
    so the face stays large enough at the model's 320×240 input. Returns the photos' names.
    """
    import cv2
    import numpy as np

    from ferhal.fer import Recognizer

    folder.mkdir(parents=True, exist_ok=True)
    recognizer = Recognizer.load("default")
    faces_dir = files("ferhal") / "data" / "faces"
    per_photo = max(1, round(fps * hold))
    n = 0
    for name in PHOTOS:
        img = cv2.imdecode(np.frombuffer((faces_dir / name).read_bytes(), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise FerhalError(f"bundled photo {name} does not decode")
        found = recognizer(img)
        if found:
            x, y, w, h = found[0].box
        else:  # no face found: use the whole photo
            x, y, w, h = 0, 0, img.shape[1] // 2, img.shape[0] // 2
        cw = int(w * 2.5)
        ch = cw * 3 // 4
        cx, cy = x + w // 2, y + h // 2
        padded = cv2.copyMakeBorder(img, ch, ch, cw, cw, cv2.BORDER_REPLICATE)
        crop = padded[cy - ch // 2 + ch : cy + ch // 2 + ch, cx - cw // 2 + cw : cx + cw // 2 + cw]
        scene = cv2.resize(crop, (640, 480), interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".png", scene)
        if not ok:
            raise FerhalError(f"cannot write the scene of {name}")
        first = folder / f"{n:04d}.png"
        first.write_bytes(buf.tobytes())
        n += 1
        for _ in range(per_photo - 1):
            os.symlink(first.name, folder / f"{n:04d}.png")
            n += 1
    return list(PHOTOS)


# --------------------------------------------------------------------------- what the robots show

def icub_faces() -> dict[tuple[int, int, int], Expression]:
    """The eyebrow and mouth codes of each category under the default mapping, for reading the mock."""
    from ferhal.drivers.icub_face_serial import default_emotions, default_mapping, face_codes

    mapping, emotions = default_mapping(), default_emotions()
    out: dict[tuple[int, int, int], Expression] = {}
    for e in Expression:
        c = face_codes(e, mapping, emotions)
        out.setdefault((c.get("L", -1), c.get("R", -1), c.get("M", -1)), e)
    return out


def pepper_colours() -> dict[int, Expression]:
    """The eye colour of each category under the default palette."""
    from ferhal.drivers.pepper_leds.palette import Palette

    pal = Palette.default()
    return {pal[e]: e for e in Expression}


@dataclass
class RobotView:
    """What the demo knows of one robot: the decisions sent to it and what its device shows."""

    name: str
    shown: Expression | None = None
    history: list[Expression] = field(default_factory=list)
    decisions: int = 0
    last_decision: ExpressionMessage | None = None
    #: capture stamp -> the device receiving the command (last iCub byte, the fadeRGB call)
    latencies_ms: list[float] = field(default_factory=list)

    def device_shows(self, e: Expression | None) -> bool:
        """Note what the device shows now; True if it changed."""
        if e is None or e == self.shown:
            return False
        self.shown = e
        if not self.history or self.history[-1] != e:
            self.history.append(e)
        return True

    def device_received(self, e: Expression | None, when_us: int) -> None:
        """The device got the command for ``e`` at ``when_us``: measure from the capture stamp."""
        d = self.last_decision
        if e is not None and d is not None and d.category == e and when_us >= d.stamp:
            self.latencies_ms.append((when_us - d.stamp) / 1000)


class Monitor:
    """Watches the bus and the mock devices, keeps the figures for the table and the summary."""

    def __init__(self, bus: Any, icub_mock: Any, pepper_mock: Any, out: Path) -> None:
        self.bus = bus
        self.icub = icub_mock
        self.pepper = pepper_mock
        self.out = out
        self.views = {r: RobotView(r) for r in ROBOTS}
        self.status: dict[str, str] = {}
        self.model_msgs = 0
        self.model_latency_ms: list[float] = []
        self.raw_seen: Counter[str] = Counter()
        self._faces = icub_faces()
        self._colours = pepper_colours()
        self._lock = threading.Lock()
        self.snapshots: list[str] = []
        self._pepper_calls = 0
        self._icub_last: tuple[int, int, int] | None = None
        self.frames = 0
        bus.subscribe("ferhal/expressions/+", self._on_expression)
        bus.subscribe("ferhal/status/#", self._on_status)
        bus.subscribe("ferhal/frames/webcam", self._on_frame, raw=True)

    def _on_frame(self, topic: str, payload: bytes) -> None:
        with self._lock:
            self.frames += 1

    def _on_expression(self, topic: str, msg: Any) -> None:
        if not isinstance(msg, ExpressionMessage):
            return
        name = topic.rsplit("/", 1)[-1]
        with self._lock:
            if name in self.views:
                v = self.views[name]
                v.decisions += 1
                v.last_decision = msg
            else:
                self.model_msgs += 1
                self.model_latency_ms.append((now_us() - msg.stamp) / 1000)
                self.raw_seen[(msg.raw if msg.raw is not None else msg.category).name.lower()] += 1

    def _on_status(self, topic: str, msg: Any) -> None:
        if isinstance(msg, StatusMessage):
            node = topic.split("/", 2)[-1]
            with self._lock:
                self.status[node] = f"{msg.state.name.lower()}{': ' + msg.detail if msg.detail else ''}"

    def icub_changed(self, mock: Any) -> None:
        """The face-board mock's change callback, run by its reader thread right after the bytes arrive."""
        st = mock.state
        key = (st.left, st.right, st.mouth)
        if key != self._icub_last:
            self._icub_last = key
            with self._lock:
                self.views["icub"].device_received(self._faces.get(key), now_us())

    def poll(self) -> None:
        """Read what the devices show now; snapshot each newly shown expression's picture."""
        calls = self.pepper.calls_since(self._pepper_calls)
        self._pepper_calls += len(calls)
        st = self.icub.state
        icub_e = self._faces.get((st.left, st.right, st.mouth))
        try:
            pepper_e = self._colours.get(self.pepper.colour("FaceLeds"))
        except Exception:  # the mock refuses an unknown group only if its layout changed
            pepper_e = None
        with self._lock:
            pv = self.views["pepper"]
            for c in calls:
                if (c.method == "fadeRGB" and c.error is None and len(c.args) == 3
                        and isinstance(c.args[1], int) and c.args[0] != "ChestLeds"):
                    pv.device_received(self._colours.get(c.args[1]), int(c.stamp * 1e6))
            for name, e in (("icub", icub_e), ("pepper", pepper_e)):
                if self.views[name].device_shows(e) and e is not None:
                    self._snapshot(name, e)

    def _snapshot(self, robot: str, e: Expression) -> None:
        name = f"{robot}-{e.name.lower()}.png"
        try:
            save_picture(self.out, name, self.icub.render() if robot == "icub" else self.pepper.render())
        except Exception as exc:  # a picture is a nicety; the demo goes on
            log.warning("no picture %s: %s", name, exc)

    def table(self, elapsed: float) -> str:
        """The live table, as text."""
        with self._lock:
            lines = [f"ferhal demo  {elapsed:5.1f} s", "",
                     f"{'robot':<8} {'device shows':<14} {'decisions':>9} {'latency p50':>12}  history"]
            for v in self.views.values():
                p50 = f"{statistics.median(v.latencies_ms):.0f} ms" if v.latencies_ms else "-"
                hist = " → ".join(e.label for e in v.history[-6:])
                shown = v.shown.label if v.shown is not None else "-"
                lines.append(f"{v.name:<8} {shown:<14} {v.decisions:>9} {p50:>12}  {hist}")
            lines += ["", f"model: {self.model_msgs} expressions; "
                      f"{self.status.get('s-1-fer1', 'starting')}"]
        return "\n".join(lines)

    def summary(self, seconds: float) -> dict[str, Any]:
        """The figures at the end, as plain data."""
        with self._lock:
            robots = {}
            for v in self.views.values():
                lat = sorted(v.latencies_ms)
                robots[v.name] = {
                    "shown": [e.name.lower() for e in v.history],
                    "decisions": v.decisions,
                    "latency_ms": {
                        "p50": round(statistics.median(lat), 1) if lat else None,
                        "p99": round(percentile(lat, 99), 1) if lat else None,
                        "max": round(lat[-1], 1) if lat else None,
                        "n": len(lat),
                        "all": [round(x, 2) for x in lat],
                    },
                }
            mlat = sorted(self.model_latency_ms)
            model_lat = {"p50": round(statistics.median(mlat), 1) if mlat else None,
                         "p99": round(percentile(mlat, 99), 1) if mlat else None, "n": len(mlat)}
            pictures = sorted(str(self.out / n) for n in os.listdir(self.out)
                              if n.endswith(".png") and not n.startswith("."))
            return {"seconds": round(seconds, 1), "robots": robots, "model_expressions": self.model_msgs,
                    "frames": self.frames, "model_latency_ms": model_lat,
                    "model_raw": dict(self.raw_seen), "status": dict(self.status), "pictures": pictures}


def save_picture(folder: Path, name: str, image: Any) -> None:
    """Encode a BGR image as PNG and write it safely into the output folder."""
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise FerhalError(f"cannot encode {name}")
    write_file(folder, name, buf.tobytes())


# --------------------------------------------------------------------------- running it

class DemoFailed(FerhalError):
    """A component of the demo failed: the message names it and why; ``code`` is the exit status."""

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code


def build_parser() -> argparse.ArgumentParser:
    """The ``ferhal demo`` argument parser."""
    p = argparse.ArgumentParser(prog="ferhal demo", description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0, help="how long to run (default 20)")
    p.add_argument("--out", default="ferhal-demo",
                   help="where the pictures, summary.json and logs/ go; a folder of yours that only you may "
                        "write (default ./ferhal-demo)")
    p.add_argument("--source", default=None,
                   help="camera source: default the bundled photographs; 0 for a webcam, or a file, folder, URL")
    p.add_argument("--port", type=int, default=0,
                   help="the broker's port on 127.0.0.1 (default 0: any free port, printed at the start)")
    p.add_argument("--fps", type=float, default=10.0, help="camera frames per second (default 10)")
    p.add_argument("--camera-size", default="640x480", metavar="WxH",
                   help="the camera's frame size (default 640x480, Pepper's; the model gets 320x240)")
    p.add_argument("--hold", type=float, default=3.0, help="seconds each bundled photo is shown (default 3)")
    p.add_argument("--view", action="store_true",
                   help="also serve the live web page (ferhal view) on 127.0.0.1 (default off)")
    p.add_argument("--view-port", type=int, default=8420, metavar="PORT",
                   help="the live page's port with --view (default 8420; 0 = any free)")
    p.add_argument("--no-table", action="store_true", help="print a line per second instead of a live table")
    p.add_argument("--record", action="store_true",
                   help="also record the whole bus to OUT/session.mcap (needs the record extra; default off)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging (default off)")
    p.add_argument("-q", "--quiet", action="store_true", help="print only the summary (default off)")
    return finish(p)


def main(argv: list[str]) -> int:
    """Entry from ``ferhal``: argv[0] is ``demo``."""
    args = build_parser().parse_args(argv[1:])
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.seconds <= 0 or args.fps <= 0 or args.hold <= 0:
        print("ferhal demo: --seconds, --fps and --hold must be positive", file=sys.stderr)
        return 2
    if not 0 <= args.port <= 65535:
        print(f"ferhal demo: --port {args.port}: must be 0..65535 (0: any free port)", file=sys.stderr)
        return 2
    if not 0 <= args.view_port <= 65535:
        print(f"ferhal demo: --view-port {args.view_port}: must be 0..65535 (0 = any free)", file=sys.stderr)
        return 2
    try:
        cam_w, cam_h = (int(x) for x in args.camera_size.lower().split("x"))
        if not (1 <= cam_w <= 16384 and 1 <= cam_h <= 16384):
            raise ValueError
    except ValueError:
        print(f"ferhal demo: --camera-size {args.camera_size!r}: expected WIDTHxHEIGHT, e.g. 320x240",
              file=sys.stderr)
        return 2
    args.cam_w, args.cam_h = cam_w, cam_h
    out = Path(args.out)
    try:
        prepare_dir(out)
        logs = prepare_dir(out / "logs", "--out logs folder")
        if args.source is not None:
            check_source(args.source)
    except ConfigError as exc:
        print(f"ferhal demo: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with tempfile.TemporaryDirectory(prefix="ferhal-demo-") as tmp:
        try:
            return _run(args, out, logs, Path(tmp), stop)
        except DemoFailed as exc:
            print(f"ferhal demo: {exc}", file=sys.stderr)
            return exc.code
        except _ViewConfigError as exc:  # --view without the extra `view`, or its port taken
            print(f"ferhal demo: {exc}", file=sys.stderr)
            return 2
        except FerhalError as exc:
            print(f"ferhal demo: {exc}", file=sys.stderr)
            return 1


def check_source(spec: str) -> None:
    """Open ``--source`` and read one frame now, so a missing webcam or a file that is no image is named at once."""
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")  # OpenCV's own warnings would only repeat ours
    from ferhal.fer.cam import open_source

    hint = ("give a webcam that exists, an image, a folder of images, a video or a stream URL, "
            "or leave --source out for the bundled photographs")
    try:
        frames = open_source(spec)
        try:
            next(frames)
        except StopIteration:
            raise ConfigError(f"camera: --source {spec!r} gives no frame (not a readable image or video); "
                              f"{hint}") from None
        finally:
            frames.close()
    except ConfigError as exc:
        text = str(exc)
        raise ConfigError(text if text.startswith("camera:") else f"camera: --source failed: {text}; {hint}") from None


class BrokerThread:
    """ferhal's broker, in this process on its own event loop: the demo knows the port it bound, and that the
    listener there is its own (never some other program that happens to listen on that port)."""

    def __init__(self, port: int, logfile: Path) -> None:
        self.port = port
        self.logfile = logfile
        self._loop: asyncio.AbstractEventLoop | None = None
        self._broker: Any = None
        self._thread: threading.Thread | None = None
        self._handler: logging.Handler | None = None

    def start(self) -> int:
        """Bind and serve; returns the bound port. DemoFailed (exit 2) when ``--port`` cannot be bound."""
        from ferhal.broker import Broker, BrokerConfig

        self._handler = logging.StreamHandler(os.fdopen(open_log(self.logfile.parent, self.logfile.name), "a"))
        self._handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        blog = logging.getLogger("ferhal.broker")
        blog.addHandler(self._handler)
        blog.setLevel(logging.INFO)
        blog.propagate = False
        self._loop = asyncio.new_event_loop()
        self._broker = Broker(BrokerConfig(host="127.0.0.1", port=self.port))
        try:
            self._loop.run_until_complete(self._broker.start())
        except OSError as exc:
            self._loop.close()
            if exc.errno == errno.EADDRINUSE:
                raise DemoFailed(f"broker: --port {self.port}: 127.0.0.1:{self.port} is already in use; "
                                 f"choose another port, or 0 for any free one", 2) from None
            raise DemoFailed(f"broker: cannot listen on 127.0.0.1:{self.port}: {exc.strerror or exc}", 2) from None
        self._thread = threading.Thread(target=self._loop.run_forever, name="demo-broker", daemon=True)
        self._thread.start()
        return int(self._broker.addresses["mqtt"][1])

    def stop(self) -> None:
        loop = self._loop
        if loop is not None and self._thread is not None:
            try:
                asyncio.run_coroutine_threadsafe(self._broker.stop(), loop).result(timeout=10)
            except Exception as exc:  # stopping is best effort; the process ends anyway
                log.debug("broker stop: %s", exc)
            loop.call_soon_threadsafe(loop.stop)
            self._thread.join(timeout=10)
            loop.close()
        if self._handler is not None:
            logging.getLogger("ferhal.broker").removeHandler(self._handler)
            self._handler.close()


class _ViewConfigError(ConfigError):
    """``ferhal view`` refused its configuration (exit 2 of the view: the demo exits 2 too)."""


class NodeProcess:
    """One node of the demo as its own ``ferhal run`` process, restarted if it dies; its log is OUT/logs/NODE.log."""

    def __init__(self, template: str, node: str, sets: dict[str, str], verbose: bool, logdir: Path) -> None:
        self.node = node
        self.cmd = [sys.executable, "-P", "-m", "ferhal.cli", "run", template, "--node", node,
                    *(["-v"] if verbose else [])]
        for k, v in sets.items():
            self.cmd += ["--set", f"{k}={v}"]
        self.log = logdir / f"{node}.log"
        self._fd = open_log(logdir, self.log.name)
        self.proc: subprocess.Popen[bytes] | None = None
        self.restarts = 0

    def start(self) -> None:
        from ferhal.topology.runner import _die_with_parent

        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.DEVNULL, stdout=self._fd, stderr=subprocess.STDOUT,
                                     preexec_fn=_die_with_parent if sys.platform == "linux" else None)

    def poll(self) -> None:
        """Restart the node if it exited (a node killed and started again rejoins); a configuration error
        (exit 2) is not restarted: the demo stops and says which node failed and why."""
        if self.proc is not None and self.proc.poll() is not None:
            code = self.proc.returncode
            if code == 2:
                raise DemoFailed(f"node {self.node} stopped with a configuration error: {self.last_lines(1)} "
                                 f"(log: {self.log})")
            log.warning("node %s exited with %s; restarting it (log: %s)", self.node, code, self.log)
            self.restarts += 1
            self.start()

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)

    def close(self) -> None:
        os.close(self._fd)

    def last_lines(self, n: int = 5) -> str:
        try:
            lines = [ln for ln in self.log.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return "\n".join(lines[-n:])


def _verdict(monitor: Monitor, nodes: dict[str, NodeProcess], logs: Path) -> str | None:
    """Why the run did not do its job (no frames, no expressions, a robot that showed nothing), or None."""
    st = monitor.status
    cam = nodes["pc-webcam"]
    if monitor.frames == 0:
        return f"camera: no frames arrived on ferhal/frames/webcam; {cam.last_lines(1) or 'see ' + str(cam.log)}"
    if monitor.model_msgs == 0:
        fer = st.get("s-1-fer1") or nodes["s-1"].last_lines(1)
        return (f"model: {monitor.frames} frame(s) in, no expression out (no face found?); fer: {fer}; "
                f"log: {nodes['s-1'].log}")
    for robot in ROBOTS:
        if not monitor.views[robot].history:
            node = nodes[f"pc-{robot}"]
            return (f"{robot}: the device showed nothing; driver: "
                    f"{st.get(f'pc-{robot}-driver1') or node.last_lines(1)}; log: {node.log}")
    return None


def _run(args: argparse.Namespace, out: Path, logs: Path, work: Path, stop: threading.Event) -> int:
    import ferhal
    from ferhal.firmware_mocks.icub_face import IcubFaceMock
    from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock
    from ferhal.topology.model import parse_topology

    say = (lambda *a: None) if args.quiet else print
    remove_matching(out, OUT_FILES)  # an earlier run's pictures never mix with this one's
    remove_matching(logs, ("*.log",))
    if args.source is None:
        say("preparing the camera's scenes from the bundled photographs (public domain: NASA, US Navy)...")
        prepare_scenes(work / "scenes", args.fps, args.hold)
        source = str(work / "scenes")
    else:
        source = args.source
    tty = work / "ttyICUB"
    monitor: Monitor | None = None

    def on_icub_change(mock: Any) -> None:
        if monitor is not None:
            monitor.icub_changed(mock)
        try:
            save_picture(out, "icub-face.png", mock.render())
        except Exception as exc:  # a picture is a nicety; the demo goes on
            log.warning("no picture icub-face.png: %s", exc)

    broker = BrokerThread(args.port, logs / "broker.log")
    broker_port = broker.start()
    recording = _start_recording(args, broker_port, out, broker)
    icub_mock = pepper_mock = None
    nodes: list[NodeProcess] = []
    bus = None
    view = None
    started = time.monotonic()
    try:
        icub_mock = IcubFaceMock(link=tty, on_change=on_icub_change).start()
        pepper_mock = NaoqiLedsMock(port=0)
        pepper_url = pepper_mock.start() or pepper_mock.url
        template = work / "demo.toml"
        template.write_bytes((files("ferhal") / "data" / "demo.toml").read_bytes())
        sets = {
            "broker_port": str(broker_port), "source": source, "fps": f"{args.fps:g}", "tty": str(tty),
            "pepper_url": pepper_url, "cam_width": str(args.cam_w), "cam_height": str(args.cam_h),
        }
        topo = parse_topology(template.read_text(encoding="utf-8"), str(template), sets)  # fail here, not in a child
        nodes = [NodeProcess(str(template), n, sets, args.verbose, logs) for n in NODES]
        by_name = {n.node: n for n in nodes}
        bus = ferhal.connect(topo.broker, node="demo")
        monitor = Monitor(bus, icub_mock, pepper_mock, out)
        if args.view:
            view = _start_view(topo.broker, args.view_port, logs)
            print(f"live view: {view.url}", flush=True)
        for n in nodes:
            n.start()
        say(f"broker {topo.broker} (watch it: ferhal-echo 'ferhal/#' --broker {topo.broker}); "
            f"iCub face board on {icub_mock.path}; Pepper NAOqi at {pepper_url}")
        say("nodes: " + ", ".join(f"{n.node} (pid {n.proc.pid})" for n in nodes if n.proc is not None)
            + f"; logs in {logs}")
        live = sys.stdout.isatty() and not args.no_table and not args.quiet
        shown_lines = 0
        last_line = 0.0
        end = time.monotonic() + args.seconds
        while not stop.is_set() and time.monotonic() < end:
            for n in nodes:
                n.poll()
            monitor.poll()
            elapsed = time.monotonic() - started
            if monitor.frames == 0 and elapsed > FIRST_FRAME_TIMEOUT:
                cam = by_name["pc-webcam"]
                raise DemoFailed(f"camera: no frame on ferhal/frames/webcam after {FIRST_FRAME_TIMEOUT:g} s: "
                                 f"{cam.last_lines(1) or 'nothing logged'} (log: {cam.log})")
            if live:
                table = monitor.table(elapsed)
                sys.stdout.write(("\x1b[F\x1b[2K" * shown_lines) + table + "\n")
                sys.stdout.flush()
                shown_lines = table.count("\n") + 1
            elif not args.quiet and elapsed - last_line >= 1.0:
                last_line = elapsed
                v = monitor.views
                icub_now, pepper_now = (_label(v[r].shown) for r in ROBOTS)
                say(f"{elapsed:5.1f} s  icub: {icub_now:<9} pepper: {pepper_now:<9} "
                    f"model: {monitor.model_msgs} expressions")
            stop.wait(0.1)
        monitor.poll()
        elapsed = time.monotonic() - started
    finally:
        if view is not None:
            view.stop()
        if bus is not None:
            bus.close()
        for n in reversed(nodes):
            n.stop()
            n.close()
        if pepper_mock is not None:
            try:
                save_picture(out, "pepper.png", pepper_mock.render())
            except Exception as exc:  # a picture is a nicety
                log.warning("no picture pepper.png: %s", exc)
            pepper_mock.stop()
        if icub_mock is not None:
            icub_mock.close()
        if recording is not None:
            say(recording.stop())
        broker.stop()
    summary = monitor.summary(elapsed)
    failed = None if stop.is_set() else _verdict(monitor, by_name, logs)
    summary["failed"] = failed
    write_file(out, "summary.json", (json.dumps(summary, indent=1) + "\n").encode())
    print(_summary_text(summary, out))
    if failed:
        print(f"ferhal demo: {failed}", file=sys.stderr)
        return 1
    return 0


def _start_recording(args: argparse.Namespace, port: int, out: Path, broker: Any) -> Any:
    """``--record``: a recorder on the demo's broker writing OUT/session.mcap, or None."""
    if not args.record:
        return None
    try:
        from ferhal.record.recorder import BackgroundRecording, RecordError
    except ImportError as exc:
        broker.stop()
        raise DemoFailed(f"--record needs the record extra ({exc.name} is missing): pip install 'ferhal[record]'",
                         2) from None
    try:
        return BackgroundRecording(f"mqtt://127.0.0.1:{port}", out / "session.mcap").start()
    except RecordError as exc:
        broker.stop()
        raise DemoFailed(f"--record: {exc}") from None


class _ViewProcess:
    """``ferhal view`` as the demo's child process (its own interpreter: it never competes with the mocks' threads)."""

    def __init__(self, broker: str, port: int, logdir: Path) -> None:
        from ferhal.topology.runner import _die_with_parent

        self.proc = subprocess.Popen(
            [sys.executable, "-P", "-m", "ferhal.cli", "view", "--broker", broker, "--port", str(port)],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None)
        self.log = logdir / "view.log"
        assert self.proc.stdout is not None
        first = self.proc.stdout.readline()  # "ferhal view: serving URL ...", or why it cannot
        if "serving http://" not in first:
            self.proc.wait(timeout=10)
            code = self.proc.returncode
            raise _ViewConfigError(first.strip() or "ferhal view exited") if code == 2 else FerhalError(first.strip())
        self.url = first[first.index("http://"):].split()[0]
        threading.Thread(target=self._drain, name="view-log", daemon=True).start()

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        with os.fdopen(open_log(self.log.parent, self.log.name), "a", encoding="utf-8") as fh:
            for line in self.proc.stdout:
                fh.write(line)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)


def _start_view(broker: str, port: int, logdir: Path) -> Any:
    """``ferhal view`` on loopback for ``--view``, on the demo's broker."""
    return _ViewProcess(broker, port, logdir)


def _label(e: Expression | None) -> str:
    return e.label if e is not None else "-"


def _summary_text(s: dict[str, Any], out: Path) -> str:
    lines = [f"summary after {s['seconds']} s (also in {out / 'summary.json'}):"]
    for name, r in s["robots"].items():
        lat = r["latency_ms"]
        lat_txt = (f"capture→device p50 {lat['p50']} ms over {lat['n']} change(s)" if lat["n"]
                   else "no latency measured")
        shown = " → ".join(r["shown"]) or "nothing"
        lines.append(f"  {name:<7} showed {shown}; {r['decisions']} decision(s); {lat_txt}")
    lines.append(f"  model   {s['model_expressions']} expression message(s); per-frame: {s['model_raw']}")
    lines.append(f"  pictures in {out}: " + ", ".join(Path(p).name for p in s["pictures"]))
    return "\n".join(lines)
