"""The view's web server (aiohttp): the page, its assets, a Server-Sent Events stream, and commands.

Each browser gets its own SSE writer that sends only the newest version of each changed item
(:mod:`ferhal.view.state`), so a slow tab skips frames instead of queueing them and never slows
the bus or the other tabs.
"""

from __future__ import annotations

import asyncio
import base64
import hashlib
import hmac
import ipaddress
import json
import logging
import threading
from dataclasses import dataclass
from importlib.resources import files
from typing import Any

from aiohttp import web

from ferhal.protocol import Expression, ExpressionMessage, now_us

from .state import CATEGORY_NAMES, ViewState

log = logging.getLogger("ferhal.view")

COOKIE = "ferhal_view_token"
TICK_S = 0.5
#: the subscriptions the page needs (frames, the model, the robots, the nodes)
PATTERNS = ("ferhal/frames/+", "ferhal/expressions/+", "ferhal/shown/+", "ferhal/status/#")
_STATIC = {"view.js": "text/javascript", "view.css": "text/css"}
_KEEPALIVE_S = 15.0


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class ViewConfig:
    """How the view serves: where, with which token, and whether the page may command robots."""

    host: str = "127.0.0.1"
    port: int = 8420
    token: str | None = None
    allow_commands: bool = False
    #: frames per second per camera sent to each browser (0: as fast as it takes them)
    max_fps: float = 15.0
    #: the broker's users (ferhal.broker.auth): HTTP Basic with the same names and passwords
    users: dict[str, Any] | None = None


class ViewServer:
    """The aiohttp application around one :class:`ViewState` and a bus to publish commands on."""

    def __init__(self, state: ViewState, config: ViewConfig, publish: Any = None) -> None:
        self.state = state
        self.config = config
        self.publish = publish
        self._wake: set[asyncio.Event] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pending = threading.Event()
        self._cmd_seq = 0
        self._good_basic: set[bytes] = set()
        self._closing = False  # set on shutdown: open event streams end instead of holding the exit
        state.on_change = self._changed

    # -- waking the writers from the bus thread (one scheduled callback at a time, whatever the rate)

    def _changed(self) -> None:
        loop = self._loop
        if loop is None or self._pending.is_set():
            return
        self._pending.set()
        try:
            loop.call_soon_threadsafe(self._wake_all)
        except RuntimeError:  # the loop is closing
            pass

    def _wake_all(self) -> None:
        self._pending.clear()
        for ev in self._wake:
            ev.set()

    # -- the app ---------------------------------------------------------------------------------

    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._auth], client_max_size=4096)
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/events", self._events)
        app.router.add_post("/command", self._command)
        app.on_startup.append(self._startup)
        app.on_shutdown.append(self._end_streams)
        return app

    async def _end_streams(self, app: web.Application) -> None:
        """End every open event stream, so shutdown does not wait out aiohttp's 60 s for them."""
        self._closing = True
        for ev in self._wake:
            ev.set()

    async def _startup(self, app: web.Application) -> None:
        self._loop = asyncio.get_running_loop()
        app["ticker"] = asyncio.create_task(self._ticker())

        async def stop_ticker(app: web.Application) -> None:
            app["ticker"].cancel()

        app.on_cleanup.append(stop_ticker)

    async def _ticker(self) -> None:
        while True:
            await asyncio.sleep(TICK_S)
            self.state.tick()

    @web.middleware
    async def _auth(self, request: web.Request, handler: Any) -> web.StreamResponse:
        token, users = self.config.token, self.config.users
        if token is None and users is None:
            return await handler(request)
        if token is not None:
            given = request.query.get("token")
            if given is not None and hmac.compare_digest(given.encode(), token.encode()):
                resp = await handler(request)
                resp.set_cookie(COOKIE, token, httponly=True, samesite="Strict")
                return resp
            cookie = request.cookies.get(COOKIE, "")
            if hmac.compare_digest(cookie.encode(), token.encode()):
                return await handler(request)
        if users is not None and await self._basic_ok(request.headers.get("Authorization", "")):
            return await handler(request)
        headers = {"WWW-Authenticate": 'Basic realm="ferhal view"'} if users is not None else {}
        what = "?token=T once (T = the --token)" if token is not None else "a user of the broker's users file"
        return web.Response(status=401, text=f"ferhal view: open it with {what}\n", headers=headers)

    async def _basic_ok(self, header: str) -> bool:
        """HTTP Basic credentials checked against the users file (scrypt off the loop; good ones remembered)."""
        users = self.config.users or {}
        if not header.startswith("Basic ") or len(header) > 1024:
            return False
        key = hashlib.sha256(header.encode()).digest()
        if key in self._good_basic:
            return True
        try:
            user, _, password = base64.b64decode(header[6:], validate=True).decode("utf-8").partition(":")
        except (ValueError, UnicodeDecodeError):
            return False
        stored = users.get(user)
        if stored is None or not await asyncio.to_thread(stored.verify, password.encode()):
            return False
        if len(self._good_basic) < 64:
            self._good_basic.add(key)
        return True

    async def _index(self, request: web.Request) -> web.Response:
        text = (files("ferhal.view") / "static" / "index.html").read_text(encoding="utf-8")
        return web.Response(text=text, content_type="text/html", headers={"Cache-Control": "no-store"})

    async def _static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in _STATIC:
            raise web.HTTPNotFound()
        body = (files("ferhal.view") / "static" / name).read_bytes()
        return web.Response(body=body, content_type=_STATIC[name], headers={"Cache-Control": "no-store"})

    async def _events(self, request: web.Request) -> web.StreamResponse:
        resp = web.StreamResponse(headers={"Content-Type": "text/event-stream", "Cache-Control": "no-store",
                                           "X-Accel-Buffering": "no"})
        await resp.prepare(request)
        wake = asyncio.Event()
        self._wake.add(wake)
        sent: dict[str, int] = {}
        frame_sent: dict[str, float] = {}  # camera item -> when this browser last got one (for --max-fps)
        interval = 1.0 / self.config.max_fps if self.config.max_fps > 0 else 0.0
        loop = asyncio.get_running_loop()
        self.state.viewers += 1
        try:
            wake.set()
            wait = _KEEPALIVE_S
            while True:
                try:
                    await asyncio.wait_for(wake.wait(), wait)
                except TimeoutError:
                    if wait >= _KEEPALIVE_S:
                        await resp.write(b": keep-alive\n\n")
                        continue
                wake.clear()
                if self._closing:  # the browser's EventSource reconnects to the next view
                    break
                wait = _KEEPALIVE_S
                versions = self.state.versions()
                for key, version in versions.items():
                    if sent.get(key) == version:
                        continue
                    is_frame = key.startswith("frame:")
                    if is_frame and interval:
                        due = frame_sent.get(key, 0.0) + interval - loop.time()
                        if due > 0:  # too soon for this browser: the newest frame goes when it is due
                            wait = min(wait, due)
                            continue
                        frame_sent[key] = loop.time()
                    data = await asyncio.to_thread(self.state.item_json, key) if is_frame \
                        else self.state.item_json(key)
                    sent[key] = version
                    if data is None:
                        continue
                    # one write per item, awaited: a slow browser holds this writer, not the others
                    await resp.write(f"event: {key.split(':', 1)[0]}\ndata: {data}\n\n".encode())
                for key in [k for k in sent if k not in versions]:
                    del sent[key]
        except (ConnectionResetError, RuntimeError):  # the browser went away mid-stream
            self.state.viewers_gone += 1
        except asyncio.CancelledError:
            self.state.viewers_gone += 1
            raise
        finally:
            self._wake.discard(wake)
            self.state.viewers -= 1
        return resp

    async def _command(self, request: web.Request) -> web.Response:
        if not self.config.allow_commands or self.publish is None:
            return web.json_response({"error": "read-only view: start it with --allow-commands"}, status=403)
        if request.headers.get("X-Ferhal-View") != "1":  # a cross-site form cannot set this header
            return web.json_response({"error": "missing X-Ferhal-View header"}, status=403)
        try:
            body = json.loads(await request.read())
            robot = str(body["robot"])
            category = Expression.parse(str(body["category"]))
        except Exception:
            return web.json_response({"error": "expected {\"robot\": NAME, \"category\": NAME}"}, status=400)
        if robot not in self.state.robots:
            return web.json_response({"error": f"unknown robot {robot!r}"}, status=404)
        self._cmd_seq += 1
        msg = ExpressionMessage(source="view", seq=self._cmd_seq % (1 << 32), stamp=now_us(), category=category)
        topic = f"ferhal/expressions/{robot}"
        await asyncio.to_thread(self.publish, topic, msg)
        return web.json_response({"published": topic, "category": CATEGORY_NAMES[category]})


async def serve(server: ViewServer, stop: asyncio.Event, ready: Any = None) -> None:
    """Run the site until ``stop`` is set; ``ready(port)`` is called once it listens."""
    runner = web.AppRunner(server.app(), handle_signals=False, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, server.config.host, server.config.port, reuse_address=True)
    try:
        await site.start()
        sockets = getattr(site._server, "sockets", None) or []
        port = sockets[0].getsockname()[1] if sockets else server.config.port
        if ready is not None:
            ready(port)
        await stop.wait()
    finally:
        await runner.cleanup()
