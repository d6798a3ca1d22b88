"""``ferhal view``: subscribe to the bus and serve the live page (the web server is the extra ``view``)."""

from __future__ import annotations

import argparse
import asyncio
import errno
import logging
import signal
import sys
import threading
from dataclasses import dataclass
from typing import Any

from ferhal.errors import ConfigError
from ferhal.protocol.errors import FerhalError

from . import DEFAULT_PORT

PROG = "ferhal view"
log = logging.getLogger("ferhal.view")


def build_parser() -> argparse.ArgumentParser:
    """The ``ferhal view`` command line."""
    p = argparse.ArgumentParser(prog=PROG, description="Serve a live web page of the cameras, the model, "
                                "the robots' faces and the nodes, from the bus.")
    p.add_argument("--broker", default="mqtt://127.0.0.1:1883", metavar="URL",
                   help="broker URL (default mqtt://127.0.0.1:1883)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default 127.0.0.1); any other than loopback needs --token")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT}; 0 = any free)")
    p.add_argument("--token", default=None,
                   help="secret a browser must give once as ?token=T (then a cookie); default none")
    p.add_argument("--users", default=None, metavar="FILE",
                   help="the broker's users file: browsers log in with HTTP Basic as one of its users (default none)")
    p.add_argument("--allow-commands", action="store_true",
                   help="let the page publish expressions to robots (default: read-only)")
    p.add_argument("--max-fps", type=float, default=15.0,
                   help="frames per second per camera sent to each browser (default 15; 0 = no cap)")
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages (default warnings only)")
    p.add_argument("--version", action="store_true", help="print the version and exit")
    return p


def check_config(host: str, port: int, token: str | None, users: str | None = None) -> None:
    """ConfigError for a port out of range, or a non-loopback host without a token or users file."""
    from .server import is_loopback  # noqa: PLC0415 - only with the extra installed

    if not 0 <= port <= 65535:
        raise ConfigError(f"--port {port}: must be 0..65535 (0 = any free port)")
    if token is not None and not token.strip():
        raise ConfigError("--token is empty: give a secret, e.g. --token \"$(openssl rand -hex 16)\"")
    if not is_loopback(host) and token is None and users is None:
        raise ConfigError(f"--host {host}: serving beyond loopback needs --token T (browsers then open "
                          "http://HOST:PORT/?token=T once) or --users FILE (the broker's users file)")


def load_users(path: str | None) -> dict[str, Any] | None:
    """The broker's users file, or None; ConfigError when it cannot be read."""
    if path is None:
        return None
    from ferhal.broker.auth import load_password_file

    return load_password_file(path)  # ConfigError naming the file when it cannot be read


def _missing_extra() -> str | None:
    try:
        import aiohttp  # noqa: F401
    except ImportError:
        return "the web server is not installed: pip install 'ferhal[view]'"
    return None


@dataclass
class ViewHandle:
    """A view running in a background thread (``ferhal demo --view``): its URL, and how to stop it."""

    url: str
    port: int
    state: Any
    _stop: Any
    _thread: threading.Thread
    _bus: Any

    def stop(self, timeout: float = 10.0) -> None:
        """Stop serving, close the bus, join the thread."""
        self._stop()
        self._thread.join(timeout)
        self._bus.close()


def _url(host: str, port: int, token: str | None) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/" + (f"?token={token}" if token else "")


def _attach(bus: Any, state: Any) -> None:
    from .server import PATTERNS

    for pattern in PATTERNS:
        bus.subscribe(pattern, state.ingest, raw=True)
    # what the bus client drops before the view sees it (over a topic's size limit) is said on the page too
    bus.drop_listeners.append(lambda topic, _size, reason: state.drop(reason, topic))


def start_view(broker: str, host: str = "127.0.0.1", port: int = DEFAULT_PORT, token: str | None = None,
               allow_commands: bool = False, node: str = "view", max_fps: float = 15.0,
               users: str | None = None) -> ViewHandle:
    """Connect to ``broker`` and serve the view from a background thread; returns once it listens."""
    missing = _missing_extra()
    if missing:
        raise ConfigError(missing)
    check_config(host, port, token, users)
    user_table = load_users(users)
    import ferhal

    from .server import ViewConfig, ViewServer, serve
    from .state import ViewState

    bus = ferhal.connect(broker, node=node)
    state = ViewState(allow_commands=allow_commands)
    server = ViewServer(state, ViewConfig(host, port, token, allow_commands, max_fps, user_table), publish=bus.publish)
    loop = asyncio.new_event_loop()
    stop_ev: list[asyncio.Event] = []
    ready = threading.Event()
    got: dict[str, Any] = {}

    def run() -> None:
        asyncio.set_event_loop(loop)

        async def main() -> None:
            stop_ev.append(asyncio.Event())
            def on_ready(port: int) -> None:
                got["port"] = port
                ready.set()

            await serve(server, stop_ev[0], ready=on_ready)

        try:
            loop.run_until_complete(main())
        except Exception as exc:
            got["error"] = exc
            ready.set()
        finally:
            loop.close()

    thread = threading.Thread(target=run, name="ferhal-view", daemon=True)
    thread.start()
    if not ready.wait(15) or "error" in got:
        bus.close()
        exc = got.get("error")
        if isinstance(exc, OSError) and exc.errno == errno.EADDRINUSE:
            raise ConfigError(f"--port {port} on {host} is in use: choose another port, or 0 for any free one")
        raise FerhalError(f"the view cannot serve on {host}:{port}: {exc}") from None
    _attach(bus, state)
    bus.set_status(1, f"serving {_url(host, got['port'], None)}")

    def stop() -> None:
        if stop_ev and not loop.is_closed():
            loop.call_soon_threadsafe(stop_ev[0].set)

    return ViewHandle(_url(host, got["port"], token), got["port"], state, stop, thread, bus)


def main(argv: list[str]) -> int:
    """Entry from ``ferhal``: argv[0] is ``view``. 0 after Ctrl-C, 2 for a usage error, 1 at runtime."""
    args = build_parser().parse_args(argv[1:])
    if args.version:
        from ferhal import __version__

        print(f"{PROG} {__version__}")
        return 0
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    missing = _missing_extra()
    if missing:
        print(f"{PROG}: {missing}", file=sys.stderr)
        return 2
    try:
        check_config(args.host, args.port, args.token, args.users)
        if not 0 <= args.max_fps <= 1000:
            raise ConfigError(f"--max-fps {args.max_fps:g}: must be 0..1000 (0 = no cap)")
    except ConfigError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        view = start_view(args.broker, args.host, args.port, args.token, args.allow_commands,
                          max_fps=args.max_fps, users=args.users)
    except ConfigError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    except FerhalError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 1
    mode = "commands allowed" if args.allow_commands else "read-only"
    print(f"{PROG}: serving {view.url} ({mode}) from {args.broker}; Ctrl-C stops", flush=True)
    try:
        while not stop.wait(0.5):
            if not view._thread.is_alive():
                print(f"{PROG}: the web server stopped", file=sys.stderr)
                return 1
    finally:
        view.stop()
    return 0
