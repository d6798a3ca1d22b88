"""The view against bad input, floods, slow and vanishing browsers, and its access rules."""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from urllib.parse import urlsplit

import cbor2
import cv2
import numpy as np
import pytest

import ferhal
from ferhal.protocol import Encoding, Expression, ExpressionMessage, FrameMessage, StatusMessage, now_us

DROPS_JS = "const d = document.getElementById('drops'); return [+d.dataset.total, d.textContent];"
ICUB_M_JS = """
let c = 0;
for (const s of document.querySelectorAll('#robot-icub .seg.lit[data-part="M"]')) c |= +s.dataset.bit;
return c;
"""


def _jpeg(seq: int, noise: bool = False) -> bytes:
    """A 320x240 JPEG; with ``noise`` about 100 KB, so that a few fill the socket buffers."""
    if noise:
        img = np.random.default_rng(seq).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    else:
        img = np.full((240, 320, 3), (seq * 37) % 255, np.uint8)
    cv2.putText(img, str(seq), (20, 200), cv2.FONT_HERSHEY_SIMPLEX, 5, (255, 255, 255), 8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert ok
    return buf.tobytes()


def _shown(mouth: int, seq: int = 0) -> ExpressionMessage:
    return ExpressionMessage(source="icub", seq=seq, stamp=now_us(), category=Expression.HAPPY,
                             commands=("L02", "R02", f"M{mouth:02X}", "S70"), shown_at=now_us())


@pytest.fixture
def setup(mosquitto_with, view):
    broker = mosquitto_with("")
    bus = ferhal.connect(broker.url, node="robust-test")
    yield broker, bus, view
    bus.close()


def _open_events(url: str, rcvbuf: int | None = None) -> socket.socket:
    u = urlsplit(url)
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(10)
    s.connect((u.hostname, u.port))
    s.sendall(f"GET /events HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nAccept: text/event-stream\r\n\r\n".encode())
    return s


def test_bad_frames_statuses_and_floods_are_dropped_and_said(setup, browser, poll) -> None:
    broker, bus, view = setup
    _proc, url = view("--broker", broker.url)
    browser.get(url)
    poll(lambda: browser.find_element("id", "conn").get_attribute("data-state") == "open", 10, "stream open")
    bus.publish("ferhal/frames/cam0", b"\xa1\x00\x02garbage")  # not a message
    bus.publish("ferhal/frames/cam0", FrameMessage(source="cam0", width=4, height=4, encoding=Encoding.JPEG,
                                                   data=b"not a jpeg at all"))
    huge = cbor2.dumps({0: 3, 1: 0, 2: now_us(), 3: "big", 30: 1, 31: "x" * 300}, canonical=True)
    bus.publish("ferhal/status/big", huge, retain=False)  # detail over the 256 bytes of docs/PROTOCOL.md
    bus.publish("ferhal/status/bigger", b"\x00" * 10_000)  # over the 4 KiB limit for statuses
    total, text = poll(lambda: (d := browser.execute_script(DROPS_JS))[0] >= 4 and d, 10, "four drops reported")
    assert "undecodable" in text and "not an image" in text and "oversize" in text and "detail" in text
    # the view still serves: a good frame and a robot appear
    bus.publish("ferhal/frames/cam0", FrameMessage(source="cam0", width=320, height=240, encoding=Encoding.JPEG,
                                                   data=_jpeg(1), seq=1))
    poll(lambda: browser.execute_script(
        "const i = document.querySelector('#camera-cam0 img'); return i && i.naturalWidth === 320;"), 10,
        "the good frame shown")
    # a flood: more nodes than the view keeps, and a burst of expressions
    for i in range(300):
        bus.publish(f"ferhal/status/flood-{i}", StatusMessage(source=f"flood-{i}", state=1))
    for i in range(3000):
        bus.publish("ferhal/expressions/esr9", ExpressionMessage(source="esr9", seq=i, category=i % 8))
    bus.flush(10)
    poll(lambda: "too many nodes" in browser.execute_script(DROPS_JS)[1], 20, "the node flood reported")
    rows = browser.execute_script("return document.querySelectorAll('#nodes tbody tr').length")
    assert rows == 256  # ferhal.view.state.MAX_NODES, the rest dropped and counted
    t0 = time.monotonic()
    bus.publish("ferhal/shown/icub", _shown(0x38), retain=True)
    poll(lambda: browser.execute_script(ICUB_M_JS) == 0x38, 10, "a robot drawn after the flood", step=0.01)
    # not starved by the flood: a generous deadline (DECISIONS: about 5x a 1 s goal), not a timing measurement
    assert time.monotonic() - t0 < 5.0


def test_slow_and_vanishing_viewers_do_not_hold_up_the_others(setup, browser, poll) -> None:
    broker, bus, view = setup
    _proc, url = view("--broker", broker.url, "--max-fps", "0")  # no cap: only back-pressure skips frames
    browser.get(url)
    poll(lambda: browser.find_element("id", "conn").get_attribute("data-state") == "open", 10, "stream open")
    # browsers that vanish mid-stream (reset connections)
    for _ in range(5):
        s = _open_events(url)
        s.recv(64)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        s.close()
    # a viewer that never reads, with a small receive buffer, while 150 frames (15 MB) go by
    slow = _open_events(url, rcvbuf=4096)
    frames = [_jpeg(i, noise=True) for i in range(150)]
    for i, data in enumerate(frames):
        bus.publish("ferhal/frames/cam1", FrameMessage(source="cam1", width=320, height=240, encoding=Encoding.JPEG,
                                                       data=data, seq=i))
        time.sleep(0.01)
    # the browser that reads gets to the newest frame regardless
    poll(lambda: browser.execute_script(
        "const i = document.querySelector('#camera-cam1 img'); return i && i.dataset.seq === '149';"), 10,
        "the newest frame in the reading browser")
    # the slow one, once it reads, gets the newest frame too, having skipped most of the others
    slow.settimeout(2)
    got = b""
    deadline = time.monotonic() + 15
    seqs: list[int] = []
    while time.monotonic() < deadline and 149 not in seqs:
        try:
            chunk = slow.recv(1 << 16)
        except TimeoutError:
            continue
        if not chunk:
            break
        got += chunk
        seqs = [json.loads(line[6:])["seq"] for line in got.split(b"\n")
                if line.startswith(b"data: {\"camera\":\"cam1\"") and line.endswith(b"}")]
    slow.close()
    assert seqs and seqs[-1] == 149, seqs[-5:]
    assert len(seqs) < 100  # only the newest at each send: most of the 150 were skipped
    stats = poll(lambda: (t := browser.find_element("id", "stats").text) and "6 disconnected" in t and t, 15,
                 "the disconnected viewers counted")
    assert "1 viewer(s)" in stats


def test_read_only_unless_allow_commands(setup, browser, poll) -> None:
    broker, bus, view = setup
    _p, ro_url = view("--broker", broker.url)
    bus.publish("ferhal/shown/icub", _shown(0x0B), retain=True)
    req = urllib.request.Request(ro_url + "command", data=b'{"robot": "icub", "category": "sad"}',
                                 headers={"X-Ferhal-View": "1"}, method="POST")
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(req, timeout=10)
    assert info.value.code == 403
    _p, url = view("--broker", broker.url, "--allow-commands")
    got: list[ExpressionMessage] = []
    lock = threading.Lock()

    def on(_t: str, m: object) -> None:
        if isinstance(m, ExpressionMessage):
            with lock:
                got.append(m)

    bus.subscribe("ferhal/expressions/icub", on)
    browser.get(url)
    button = poll(lambda: (b := browser.find_element("css selector", '#robot-icub button[data-category="sad"]'))
                  .is_displayed() and b, 10, "the command buttons")
    button.click()
    poll(lambda: any(m.category == Expression.SAD and m.source == "view" for m in list(got)), 10,
         "the button's expression on ferhal/expressions/icub")


def test_token_is_asked_once_then_a_cookie(setup, browser, poll) -> None:
    broker, _bus, view = setup
    _p, url = view("--broker", broker.url, "--token", "s3cret-t0ken")
    assert url.endswith("/?token=s3cret-t0ken")
    base = url.split("?")[0]
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(base, timeout=10)
    assert info.value.code == 401
    with pytest.raises(urllib.error.HTTPError):
        urllib.request.urlopen(base + "?token=wrong", timeout=10)
    browser.get(url)
    poll(lambda: browser.find_element("id", "conn").get_attribute("data-state") == "open", 10,
         "the stream open with the cookie alone (EventSource sends no ?token)")
    browser.get(base)  # later visits: the cookie is enough
    assert "ferhal view" in browser.title


def test_beyond_loopback_needs_a_token() -> None:
    r = subprocess.run([sys.executable, "-m", "ferhal.cli", "view", "--host", "0.0.0.0", "--port", "0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "--token" in r.stderr and "Traceback" not in r.stderr


def test_a_port_in_use_is_a_usage_error(setup, tmp_path) -> None:
    broker, _bus, view = setup
    _p, url = view("--broker", broker.url)
    port = url.rsplit(":", 1)[1].strip("/")
    r = subprocess.run([sys.executable, "-m", "ferhal.cli", "view", "--broker", broker.url, "--port", port],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "in use" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    r = subprocess.run([sys.executable, "-m", "ferhal.cli", "demo", "--view", "--view-port", port, "--seconds", "5",
                        "-q", "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "in use" in r.stderr, r.stderr


def test_frames_per_browser_are_capped_by_max_fps(setup) -> None:
    broker, bus, view = setup
    _proc, url = view("--broker", broker.url, "--max-fps", "4")
    s = _open_events(url)
    s.settimeout(1)
    t0 = time.monotonic()
    for i in range(60):
        bus.publish("ferhal/frames/cam2", FrameMessage(source="cam2", width=320, height=240,
                                                       encoding=Encoding.JPEG, data=_jpeg(i), seq=i))
        time.sleep(0.02)
    got = b""
    seqs: list[int] = []
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and 59 not in seqs:
        try:
            chunk = s.recv(1 << 16)
        except TimeoutError:
            continue
        if not chunk:
            break
        got += chunk
        seqs = [json.loads(line[6:])["seq"] for line in got.split(b"\n")
                if line.startswith(b"data: {\"camera\":\"cam2\"") and line.endswith(b"}")]
    elapsed = time.monotonic() - t0
    s.close()
    assert seqs and seqs[-1] == 59  # the newest frame always arrives
    assert len(seqs) <= 4 * elapsed + 1, (len(seqs), elapsed)  # at most 4 a second (here ~1.2 s of frames)


def test_users_file_logs_in_with_http_basic(setup, tmp_path) -> None:
    import base64

    from ferhal.broker.auth import set_password

    broker, _bus, view = setup
    users = tmp_path / "users.txt"
    set_password(users, "alice", "wonderland")
    _p, url = view("--broker", broker.url, "--users", str(users))
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(url, timeout=10)
    assert info.value.code == 401 and info.value.headers["WWW-Authenticate"].startswith("Basic")

    def get(user: str, password: str) -> int:
        auth = base64.b64encode(f"{user}:{password}".encode()).decode()
        req = urllib.request.Request(url, headers={"Authorization": f"Basic {auth}"})
        try:
            with urllib.request.urlopen(req, timeout=20) as r:
                return r.status
        except urllib.error.HTTPError as exc:
            return exc.code

    assert get("alice", "wonderland") == 200
    assert get("alice", "looking-glass") == 401
    assert get("bob", "wonderland") == 401
    r = subprocess.run([sys.executable, "-m", "ferhal.cli", "view", "--host", "0.0.0.0", "--port", "0",
                        "--users", str(tmp_path / "missing.txt"), "--broker", broker.url],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "missing.txt" in r.stderr and r.stderr.count("\n") == 1, r.stderr
