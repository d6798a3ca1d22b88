"""The view's web site in-process over HTTP on 127.0.0.1: static files, commands, HTTP Basic, keep-alives, shutdown."""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from ferhal.broker.auth import hash_password
from ferhal.protocol import Expression, ExpressionMessage, encode
from ferhal.view import server as server_mod
from ferhal.view.server import ViewConfig, ViewServer, is_loopback, serve
from ferhal.view.state import ViewState


class Site:
    """A ViewServer running on its own event loop thread; ``url`` once it listens."""

    def __init__(self, state: ViewState, config: ViewConfig, publish: Any = None) -> None:
        self.state = state
        self.server = ViewServer(state, config, publish)
        self._port: list[int] = []
        self._ready = threading.Event()
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        assert self._ready.wait(30), "the view did not start"
        self.url = f"http://127.0.0.1:{self._port[0]}"

    def _run(self) -> None:
        async def main() -> None:
            self._stop = asyncio.Event()
            await serve(self.server, self._stop, ready=lambda p: (self._port.append(p), self._ready.set()))

        self._loop.run_until_complete(main())
        self._loop.close()

    def close(self) -> None:
        if self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(30)
        assert not self._thread.is_alive()


@pytest.fixture
def site() -> Iterator[Callable[..., Site]]:
    made: list[Site] = []

    def make(config: ViewConfig | None = None, publish: Any = None, state: ViewState | None = None) -> Site:
        s = Site(state or ViewState(allow_commands=bool(config and config.allow_commands)),
                 config or ViewConfig(port=0), publish)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=20) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, dict(exc.headers), exc.read()


def _post(url: str, body: bytes, headers: dict[str, str] | None = None) -> tuple[int, Any]:
    req = urllib.request.Request(url, data=body, method="POST", headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=20) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


@pytest.mark.parametrize(("host", "loopback"), [
    ("localhost", True), ("127.0.0.1", True), ("127.8.9.10", True), ("::1", True),
    ("10.0.0.1", False), ("0.0.0.0", False), ("view.example.org", False), ("", False),
])
def test_is_loopback(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


def test_static_files_are_served_and_others_are_not_found(site) -> None:
    s = site()
    status, headers, body = _get(f"{s.url}/static/view.js")
    assert status == 200 and headers["Content-Type"].startswith("text/javascript") and body
    status, headers, _ = _get(f"{s.url}/static/view.css")
    assert status == 200 and headers["Content-Type"].startswith("text/css")
    assert _get(f"{s.url}/static/index.py")[0] == 404
    assert _get(f"{s.url}/static/..%2Fserver.py")[0] == 404


def test_commands_are_checked_then_published(site) -> None:
    published: list[tuple[str, ExpressionMessage]] = []
    s = site(ViewConfig(port=0, allow_commands=True), publish=lambda topic, msg: published.append((topic, msg)))
    s.state.ingest("ferhal/shown/pepper", encode(ExpressionMessage(source="pepper", category=Expression.NEUTRAL)))
    url, hdr = f"{s.url}/command", {"X-Ferhal-View": "1", "Content-Type": "application/json"}
    assert _post(url, b'{"robot": "pepper", "category": "happy"}') == (
        403, {"error": "missing X-Ferhal-View header"})
    bad = (400, {"error": 'expected {"robot": NAME, "category": NAME}'})
    assert _post(url, b"not json", hdr) == bad
    assert _post(url, b'{"robot": "pepper"}', hdr) == bad
    assert _post(url, b'{"robot": "pepper", "category": "bored"}', hdr) == bad
    assert _post(url, b'{"robot": "nao", "category": "happy"}', hdr) == (404, {"error": "unknown robot 'nao'"})
    assert published == []
    assert _post(url, b'{"robot": "pepper", "category": "happy"}', hdr) == (
        200, {"published": "ferhal/expressions/pepper", "category": "happy"})
    assert len(published) == 1
    topic, msg = published[0]
    assert topic == "ferhal/expressions/pepper" and msg.category == Expression.HAPPY and msg.source == "view"
    assert msg.seq == 1


def test_a_read_only_view_refuses_commands(site) -> None:
    s = site()
    assert _post(f"{s.url}/command", b'{"robot": "pepper", "category": "happy"}', {"X-Ferhal-View": "1"}) == (
        403, {"error": "read-only view: start it with --allow-commands"})


class CountingHash:
    def __init__(self, password: bytes) -> None:
        self.real = hash_password(password, n=16)
        self.calls = 0

    def verify(self, password: bytes) -> bool:
        self.calls += 1
        return self.real.verify(password)


def _basic(user: str, password: str) -> dict[str, str]:
    return {"Authorization": "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode()}


def test_http_basic_checks_once_then_remembers_and_refuses_garbage(site) -> None:
    alice = CountingHash(b"wonderland")
    s = site(ViewConfig(port=0, users={"alice": alice}))
    assert _get(s.url, _basic("alice", "wonderland"))[0] == 200
    assert _get(s.url, _basic("alice", "wonderland"))[0] == 200
    assert alice.calls == 1  # the second request was recognised without hashing again
    status, headers, body = _get(s.url, {"Authorization": "Basic !!not-base64!!"})
    assert status == 401 and headers["WWW-Authenticate"] == 'Basic realm="ferhal view"'
    assert body == b"ferhal view: open it with a user of the broker's users file\n"
    assert _get(s.url, {"Authorization": "Basic " + base64.b64encode(b"\xff\xfe:x").decode()})[0] == 401
    assert _get(s.url, {"Authorization": "Bearer abc"})[0] == 401
    assert _get(s.url, _basic("alice", "looking-glass"))[0] == 401
    assert alice.calls == 2


def _events(url: str) -> socket.socket:
    host, port = url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)), timeout=10)
    sock.sendall(b"GET /events HTTP/1.1\r\nHost: x\r\nAccept: text/event-stream\r\n\r\n")
    return sock


def _read_until(sock: socket.socket, marker: bytes, limit: int = 1 << 20) -> bytes:
    got = b""
    deadline = time.monotonic() + 20
    while marker not in got and len(got) < limit and time.monotonic() < deadline:
        chunk = sock.recv(65536)
        if not chunk:
            break
        got += chunk
    return got


def test_a_quiet_stream_gets_keep_alives(site, monkeypatch) -> None:
    monkeypatch.setattr(server_mod, "_KEEPALIVE_S", 0.2)
    monkeypatch.setattr(server_mod, "TICK_S", 3600.0)  # nothing changes by itself: only keep-alives to send
    s = site()
    with _events(s.url) as sock:
        got = _read_until(sock, b": keep-alive\n\n")
        assert got.startswith(b"HTTP/1.1 200 OK") and b"text/event-stream" in got
        assert b": keep-alive\n\n" in got and b"event: " not in got  # nothing changed: no items, only keep-alives


def test_a_stream_open_at_shutdown_ends_and_does_not_hold_up_the_exit(site) -> None:
    s = site()
    sock = _events(s.url)
    try:
        _read_until(sock, b"\r\n\r\n")
        deadline = time.monotonic() + 10
        while s.state.viewers != 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert s.state.viewers == 1
        s.close()  # asserts the site stopped within 30 s (aiohttp alone would wait 60 s for the stream)
        assert _read_until(sock, b"0\r\n\r\n").endswith(b"0\r\n\r\n")  # the stream was ended cleanly
    finally:
        sock.close()
    assert s.state.viewers == 0 and s.state.viewers_gone == 0  # the view left, not the browser
