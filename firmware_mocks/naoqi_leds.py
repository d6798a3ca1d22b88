"""A NAOqi ``ALLeds`` mock for Pepper, hosted by libqi on loopback: ``ferhal-mock pepper``.

It keeps every LED's value with fades interpolated in time (naoqi_leds_model), answers the ALLeds
calls docs/HARDWARE.md §3 lists with NAOqi's overloads, refuses unknown names as NAOqi does, logs every
call with a timestamp, and can draw the LEDs as a PNG. Written from docs/HARDWARE.md; imports no driver code.
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import logging
import signal
import sys
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from .naoqi_leds_model import ALLedsError, Layout, LedModel

log = logging.getLogger("ferhal.firmware_mocks.naoqi_leds")

SERVICE = "ALLeds"
#: the call log keeps at most this many calls (oldest dropped)
MAX_LOG = 100_000


def _import_qi() -> Any:
    try:
        import qi
    except ImportError as exc:
        raise RuntimeError(f"the Pepper mock needs libqi: pip install 'ferhal[naoqi]' ({exc})") from exc
    qi.logging.setLevel(qi.logging.ERROR)
    return qi


@dataclass(frozen=True)
class CallRecord:
    """One call received: wall-clock and monotonic stamps, method, arguments, the error if refused."""

    stamp: float
    mono: float
    method: str
    args: tuple[Any, ...]
    error: str | None = None


def _wait_released(ref: Callable[[], Any], timeout: float = 2.0) -> None:
    """Wait (bounded) until libqi has let go of a Python object it held.

    libqi frees the Python objects behind a closed session on its own threads a moment later; if the
    interpreter is finalising by then, qi_python aborts the process ("terminate called without an
    active exception"). Waiting here keeps a stop() followed by exit safe.
    """
    deadline = time.monotonic() + timeout
    while ref() is not None and time.monotonic() < deadline:
        time.sleep(0.002)


class _Completer:
    """One thread that runs callbacks at due times (fade ends), instead of a timer thread per call."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._cond = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="naoqi-mock-completer", daemon=True)
        self._thread.start()

    def at(self, due: float, fn: Callable[[], None]) -> None:
        with self._cond:
            heapq.heappush(self._heap, (due, next(self._seq), fn))
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stop and (not self._heap or self._heap[0][0] > time.monotonic()):
                    timeout = self._heap[0][0] - time.monotonic() if self._heap else 1.0
                    self._cond.wait(timeout=max(0.0, min(timeout, 1.0)))
                if self._stop:
                    due = [fn for _, _, fn in self._heap]
                    self._heap.clear()
                else:
                    due = [heapq.heappop(self._heap)[2]]
            for fn in due:
                try:
                    fn()
                except Exception:
                    log.exception("mock completion callback failed")
            if self._stop:
                return

    def close(self) -> None:
        """Run whatever is pending now and stop the thread."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout=5.0)


def _make_service_class(qi: Any) -> type:
    """The class libqi hosts: NAOqi's ALLeds methods, overloads bound by signature."""

    @qi.singleThreaded()
    class ALLeds:
        def __init__(self, mock: NaoqiLedsMock) -> None:
            self._mock = mock

        @qi.bind(qi.Void, [qi.String, qi.Int32, qi.Float], methodName="fadeRGB")
        def fadeRGB_rgb(self, name: str, rgb: int, duration: float) -> Any:
            return self._mock._fade(
                "fadeRGB", (name, rgb, duration), lambda m, now: m.fade_rgb(name, rgb, duration, now)
            )

        @qi.bind(qi.Void, [qi.String, qi.String, qi.Float], methodName="fadeRGB")
        def fadeRGB_name(self, name: str, colour: str, duration: float) -> Any:
            return self._mock._fade(
                "fadeRGB", (name, colour, duration),
                lambda m, now: m.fade_rgb(name, m.colour_by_name("fadeRGB", colour), duration, now),
            )

        @qi.bind(qi.Void, [qi.String, qi.Float, qi.Float, qi.Float, qi.Float], methodName="fadeRGB")
        def fadeRGB_floats(self, name: str, r: float, g: float, b: float, duration: float) -> Any:
            return self._mock._fade(
                "fadeRGB", (name, r, g, b, duration),
                lambda m, now: m.fade_rgb(name, (r, g, b), duration, now),
            )

        @qi.bind(qi.Void, [qi.String, qi.List(qi.Int32), qi.List(qi.Float)])
        def fadeListRGB(self, name: str, rgbs: list[int], times: list[float]) -> Any:
            return self._mock._fade(
                "fadeListRGB", (name, list(rgbs), list(times)),
                lambda m, now: m.fade_list_rgb(name, rgbs, times, now),
            )

        @qi.bind(qi.Void, [qi.String, qi.Float, qi.Float])
        def fade(self, name: str, intensity: float, duration: float) -> Any:
            return self._mock._fade(
                "fade", (name, intensity, duration), lambda m, now: m.fade(name, intensity, duration, now)
            )

        @qi.bind(qi.Void, [qi.String, qi.Float])
        def setIntensity(self, name: str, intensity: float) -> None:
            self._mock._apply(
                "setIntensity", (name, intensity), lambda m, now: m.set_intensity(name, intensity, now)
            )

        @qi.bind(qi.Float, [qi.String])
        def getIntensity(self, name: str) -> float:
            def query(m: LedModel, now: float) -> float:
                names = m.actuators_of("getIntensity", name)
                return sum(m.value(a, now) for a in names) / len(names)

            return float(self._mock._apply("getIntensity", (name,), query))

        @qi.bind(qi.Void, [qi.String])
        def reset(self, name: str) -> None:
            self._mock._apply("reset", (name,), lambda m, now: m.reset(name, now))

        @qi.bind(qi.List(qi.String), [])
        def listGroups(self) -> list[str]:
            return list(self._mock._apply("listGroups", (), lambda m, now: sorted(m.layout.groups)))

        @qi.bind(qi.List(qi.String), [])
        def listLEDs(self) -> list[str]:
            return list(self._mock._apply("listLEDs", (), lambda m, now: list(m.layout.actuators)))

    return ALLeds


class NaoqiLedsMock:
    """A Pepper ALLeds service on loopback, with a Python API for tests.

    ``start()`` listens on ``host:port`` (port 0: a free one) and returns the URL; ``stop()`` and
    ``restart()`` (same port; the LEDs come back in their default state, as after a reboot) let
    tests take the robot away. ``calls`` is the call log; ``colour(name)`` the colour shown now.
    """

    def __init__(
        self,
        port: int = 0,
        host: str = "127.0.0.1",
        png_dir: str | Path | None = None,
        layout: Layout | None = None,
    ) -> None:
        self._qi = _import_qi()
        self.host = host
        self.port = int(port)
        self.png_dir = Path(png_dir) if png_dir is not None else None
        self._lock = threading.Lock()
        self._log_cond = threading.Condition(self._lock)
        self._model = LedModel(layout)
        self._log: deque[CallRecord] = deque(maxlen=MAX_LOG)
        self._total = 0
        self._session: Any = None
        self._completer: _Completer | None = None
        self._service_class = _make_service_class(self._qi)
        self._service_ref: Callable[[], Any] = lambda: None

    # -- lifecycle --------------------------------------------------------------------------------

    @property
    def url(self) -> str:
        """``tcp://host:port`` of the service."""
        return f"tcp://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        return self._session is not None

    def start(self) -> str:
        """Listen and register ALLeds; returns the URL. RuntimeError if the port cannot be had."""
        if self._session is not None:
            return self.url
        session = self._qi.Session()
        try:
            session.listenStandalone(f"tcp://{self.host}:{self.port}")
            service = self._service_class(self)
            session.registerService(SERVICE, service)
            self._service_ref = weakref.ref(service)
            del service
        except Exception as exc:
            try:
                session.close()
            except Exception as close_exc:
                log.debug("close after failed start: %s", close_exc)
            reason = str(exc).strip().splitlines()[-1].split(" [", 1)[0]  # "failed to listen ...: bind: ..."
            raise RuntimeError(f"cannot listen on tcp://{self.host}:{self.port}: {reason}") from exc
        if self.port == 0:
            ports = [int(e.rsplit(":", 1)[1]) for e in session.endpoints() if e.startswith("tcp://")]
            self.port = ports[0]
        self._completer = _Completer()
        self._session = session
        log.info("ALLeds mock listening on %s", self.url)
        self._draw_later(time.monotonic())
        return self.url

    def stop(self) -> None:
        """Close the session (clients see the robot go away); idempotent."""
        session, self._session = self._session, None
        completer, self._completer = self._completer, None
        if session is not None:
            try:
                session.close()
            except Exception as exc:
                log.debug("closing mock session: %s", exc)
            log.info("ALLeds mock on %s stopped", self.url)
        if completer is not None:
            completer.close()
        del session
        _wait_released(self._service_ref)

    def restart(self, keep_state: bool = False) -> str:
        """Stop, then start again on the same port; the LEDs reset to default unless ``keep_state``."""
        self.stop()
        if not keep_state:
            with self._lock:
                self._model.reset_all(time.monotonic())
        return self.start()

    def __enter__(self) -> NaoqiLedsMock:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    # -- the call log -----------------------------------------------------------------------------

    @property
    def calls(self) -> list[CallRecord]:
        """Every call received so far (the last MAX_LOG), oldest first."""
        with self._lock:
            return list(self._log)

    @property
    def call_count(self) -> int:
        """How many calls were received in all (not capped)."""
        with self._lock:
            return self._total

    def calls_since(self, count: int) -> list[CallRecord]:
        """The calls after the first ``count`` received (``count`` from :attr:`call_count`)."""
        with self._lock:
            skip = count - (self._total - len(self._log))
            return list(itertools.islice(self._log, max(0, skip), None))

    def wait_for_calls(self, count: int, timeout: float) -> bool:
        """Wait until ``count`` calls in all have been received; False on timeout."""
        with self._log_cond:
            return self._log_cond.wait_for(lambda: self._total >= count, timeout=timeout)

    def clear_calls(self) -> None:
        with self._lock:
            self._log.clear()
            self._total = 0

    # -- the LEDs ---------------------------------------------------------------------------------

    def colour(self, name: str, at: float | None = None) -> int:
        """The colour 0x00RRGGBB every LED of ``name`` shows at ``at`` (default now; time.monotonic())."""
        with self._lock:
            return self._model.colour(name, time.monotonic() if at is None else at)

    def colours(self, name: str, at: float | None = None) -> dict[str, int]:
        """The colour of each LED of ``name`` at ``at`` (default now)."""
        with self._lock:
            return self._model.colours(name, time.monotonic() if at is None else at)

    def settles_at(self, name: str) -> float:
        """The time.monotonic() at which the last fade on ``name`` ends."""
        with self._lock:
            return self._model.settles_at(name)

    def render(self, at: float | None = None) -> Any:
        """A BGR picture of the LEDs at ``at`` (default now)."""
        from .naoqi_leds_draw import render

        with self._lock:
            return render(self._model, time.monotonic() if at is None else at)

    def save_png(self, path: str | Path, at: float | None = None) -> Path:
        """Write the picture of the LEDs at ``at`` (default now) to ``path``."""
        from .naoqi_leds_draw import save_png

        with self._lock:
            return save_png(self._model, time.monotonic() if at is None else at, path)

    # -- what the service calls -------------------------------------------------------------------

    def _record(self, method: str, args: tuple[Any, ...], mono: float, error: str | None) -> None:
        rec = CallRecord(stamp=time.time(), mono=mono, method=method, args=args, error=error)
        with self._log_cond:
            self._log.append(rec)
            self._total += 1
            self._log_cond.notify_all()
        if error is None:
            log.debug("%s%r", method, args)
        else:
            log.info("%s%r refused: %s", method, args, error)

    def _apply(self, method: str, args: tuple[Any, ...], fn: Callable[[LedModel, float], Any]) -> Any:
        """Run ``fn`` on the model now, log the call; an ALLedsError goes back to the caller."""
        now = time.monotonic()
        try:
            with self._lock:
                result = fn(self._model, now)
        except (ALLedsError, ValueError, TypeError) as exc:
            self._record(method, args, now, str(exc))
            raise ALLedsError(str(exc)) from None
        self._record(method, args, now, None)
        if method in ("setIntensity", "reset"):
            self._draw_later(now)
        return result

    def _fade(self, method: str, args: tuple[Any, ...], fn: Callable[[LedModel, float], float]) -> Any:
        """A fade: apply it now and answer when it ends (NAOqi's fades return then)."""
        end = self._apply(method, args, fn)
        completer = self._completer
        if completer is None:
            return None
        promise = self._qi.Promise()
        completer.at(end, lambda: promise.setValue(None))
        self._draw_later(end)
        return promise.future()

    def _draw_later(self, due: float) -> None:
        if self.png_dir is None or self._completer is None:
            return
        target = self.png_dir / "pepper.png"

        def draw() -> None:
            self.save_png(target, at=due)

        self._completer.at(due, draw)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ferhal-mock pepper",
        description="A NAOqi ALLeds mock (Pepper's LEDs) hosted by libqi on loopback.",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback)")
    p.add_argument("--port", type=int, default=0, help="TCP port (default 0: a free port; NAOqi uses 9559)")
    p.add_argument("--png-dir", type=Path, default=None, metavar="DIR", help="write DIR/pepper.png after each change")
    g = p.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", action="store_true", help="log every call")
    g.add_argument("-q", "--quiet", action="store_true", help="log only errors")
    from ferhal.clihelp import finish  # --version and help defaults, as every ferhal command

    return finish(p)


def main(argv: Sequence[str] | None = None) -> int:
    """Start the mock, print its URL, and run until SIGINT/SIGTERM."""
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    level = logging.DEBUG if args.verbose else logging.ERROR if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not 0 <= args.port <= 65535:
        print(f"ferhal-mock pepper: --port {args.port} is out of range 0..65535", file=sys.stderr)
        return 2
    if args.png_dir is not None:
        try:
            args.png_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            print(f"ferhal-mock pepper: cannot create --png-dir {args.png_dir}: {exc}", file=sys.stderr)
            return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        mock = NaoqiLedsMock(port=args.port, host=args.host, png_dir=args.png_dir)
        url = mock.start()
    except RuntimeError as exc:
        print(f"ferhal-mock pepper: {exc}", file=sys.stderr)
        return 1
    print(url, flush=True)
    try:
        while not stop.wait(timeout=1.0):
            pass
    finally:
        mock.stop()
    return 0


__all__ = ["CallRecord", "NaoqiLedsMock", "SERVICE", "build_parser", "main"]
