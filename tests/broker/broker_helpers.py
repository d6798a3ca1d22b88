"""Broker test helpers: ferhal-broker and a real mosquitto as subprocesses on free loopback ports, clients.

The same pub/sub tests run against both brokers, so they test MQTT behaviour, not ferhal's quirks.
"""

from __future__ import annotations

import itertools
import os
import queue
import shutil
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
import pytest

from ferhal.broker import codec

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
DEADLINE = 10.0


def free_port() -> int:
    """A free loopback TCP port (bound, read, released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(cond: Callable[[], Any], timeout: float = DEADLINE, what: str = "condition") -> Any:
    """Poll ``cond`` until it returns something truthy, or fail after ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)


def broker_command() -> list[str]:
    """The installed ferhal-broker console script (next to this Python), or the module as a fallback."""
    script = Path(sys.executable).with_name("ferhal-broker")
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "ferhal.broker.cli"]


@dataclass
class BrokerProc:
    """A running broker subprocess."""

    name: str
    port: int
    proc: subprocess.Popen[bytes]
    log: Path
    tls_port: int | None = None
    host: str = "127.0.0.1"

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None


#: how many free ports a start tries: a port is picked free, released, then bound by the broker, so another
#: program may take it in between (the broker then exits, "address already in use", and another is picked)
PORT_ATTEMPTS = 3


class PortTaken(AssertionError):
    """The broker exited because its port was taken after it was picked."""


def retry_port(start: Callable[[], BrokerProc]) -> BrokerProc:
    """``start()`` (which picks a free port each call), again while the broker finds its port taken, at most
    PORT_ATTEMPTS times in all."""
    for _attempt in range(PORT_ATTEMPTS - 1):
        try:
            return start()
        except PortTaken:
            continue
    return start()


def _wait_listening(b: BrokerProc, port: int) -> None:
    """Wait until the broker process itself listens on ``port`` (a foreign listener there does not count)."""
    from ferhal.topology.runner import listens

    def up() -> bool:
        if b.proc.poll() is not None:
            text = b.log_text()
            error = PortTaken if "address already in use" in text.lower() else AssertionError
            raise error(f"{b.name} exited with {b.proc.returncode}: {text[-2000:]}")
        if listens(b.proc.pid, port) is False:
            return False
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return True
        except OSError:
            return False

    wait_for(up, what=f"{b.name} listening on {port}")


def _stop(b: BrokerProc) -> None:
    if b.proc.poll() is None:
        b.proc.terminate()
        try:
            b.proc.wait(5)
        except subprocess.TimeoutExpired:
            b.proc.kill()
            b.proc.wait(5)


def start_ferhal(tmp: Path, config: str | None = None, args: tuple[str, ...] = (), tls: bool = False) -> BrokerProc:
    """Start ferhal-broker on a free port; ``config`` is TOML text (port added by this helper)."""
    return retry_port(lambda: _start_ferhal_once(tmp, config, args, tls))


def _start_ferhal_once(tmp: Path, config: str | None, args: tuple[str, ...], tls: bool) -> BrokerProc:
    port = free_port()
    tls_port = free_port() if tls else None
    cmd = broker_command() + ["--port", str(port), "-v", *args]
    if config is not None or tls_port:
        text = config or ""
        if tls_port:
            text = text.replace("@TLS_PORT@", str(tls_port))
        cfg = tmp / f"broker-{port}.toml"
        cfg.write_text(text)
        cmd += ["--config", str(cfg)]
    logf = tmp / f"ferhal-broker-{port}.log"
    with open(logf, "wb") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=tmp)
    b = BrokerProc("ferhal", port, proc, logf, tls_port)
    try:
        _wait_listening(b, port)
        if tls_port:
            _wait_listening(b, tls_port)
    except BaseException:
        _stop(b)
        raise
    return b


def start_mosquitto(tmp: Path) -> BrokerProc:
    """Start the real mosquitto on a free loopback port with anonymous access."""
    return retry_port(lambda: _start_mosquitto_once(tmp))


def _start_mosquitto_once(tmp: Path) -> BrokerProc:
    port = free_port()
    conf = tmp / f"mosquitto-{port}.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n")
    logf = tmp / f"mosquitto-{port}.log"
    with open(logf, "wb") as fh:
        proc = subprocess.Popen([MOSQUITTO, "-c", str(conf)], stdout=fh, stderr=subprocess.STDOUT, cwd=tmp)
    b = BrokerProc("mosquitto", port, proc, logf)
    try:
        _wait_listening(b, port)
    except BaseException:
        _stop(b)
        raise
    return b


def check_ferhal_log(b: BrokerProc) -> None:
    """A ferhal broker must never log an unhandled exception, whatever it was sent."""
    if b.name == "ferhal":
        text = b.log_text()
        assert "Traceback" not in text, text[-4000:]


@pytest.fixture(scope="module", params=["ferhal", "mosquitto"])
def broker(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[BrokerProc]:
    """Each test using this runs twice: against ferhal-broker and against mosquitto."""
    if request.param == "mosquitto" and not os.path.exists(MOSQUITTO):
        pytest.skip("mosquitto is not installed (apt-get install mosquitto)")
    tmp = tmp_path_factory.mktemp(request.param)
    b = start_ferhal(tmp) if request.param == "ferhal" else start_mosquitto(tmp)
    yield b
    alive = b.alive()
    _stop(b)
    check_ferhal_log(b)
    assert alive, f"{b.name} died during the tests"


@pytest.fixture
def ferhal_factory(tmp_path: Path) -> Iterator[Callable[..., BrokerProc]]:
    """Start ferhal brokers with custom config; all stopped (and their logs checked) at teardown."""
    started: list[BrokerProc] = []

    def make(config: str | None = None, args: tuple[str, ...] = (), tls: bool = False) -> BrokerProc:
        b = start_ferhal(tmp_path, config, args, tls)
        started.append(b)
        return b

    yield make
    for b in started:
        _stop(b)
        check_ferhal_log(b)


_ids = itertools.count()


def uid(prefix: str = "t") -> str:
    """A unique topic/client-id fragment, so tests sharing a broker never see each other's traffic."""
    return f"{prefix}{next(_ids)}-{uuid.uuid4().hex[:8]}"


@dataclass
class Received:
    topic: str
    payload: bytes
    qos: int
    retain: bool
    dup: bool = False


# paho 2.x reports MQTT 3.1.1 CONNACK codes as the MQTT 5 reason codes they map to; map them back.
_V5_TO_V3 = {0: 0, 132: 1, 133: 2, 136: 3, 134: 4, 135: 5}


@dataclass
class Paho:
    """A paho-mqtt (MQTTv311) client with blocking helpers: the 'foreign client' of these tests."""

    port: int
    client_id: str = ""
    clean: bool = True
    keepalive: int = 60
    will: tuple[str, bytes, int, bool] | None = None
    username: str | None = None
    password: str | None = None
    tls_ca: str | None = None
    messages: queue.Queue[Received] = field(default_factory=queue.Queue)

    def __post_init__(self) -> None:
        self.client = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2,
            client_id=self.client_id,
            clean_session=self.clean,
            protocol=mqtt.MQTTv311,
        )
        self.connack: queue.Queue[tuple[int, bool]] = queue.Queue()
        self.subacks: queue.Queue[list[int]] = queue.Queue()
        self.unsubacks: queue.Queue[int] = queue.Queue()
        self.disconnected = False
        c = self.client
        c.on_connect = lambda _c, _u, flags, rc, _p: self.connack.put(
            (_V5_TO_V3.get(rc.value, rc.value), bool(flags.session_present))
        )
        c.on_message = lambda _c, _u, m: self.messages.put(
            Received(m.topic, bytes(m.payload), m.qos, bool(m.retain), bool(m.dup))
        )
        c.on_subscribe = lambda _c, _u, _mid, codes, _p: self.subacks.put([r.value for r in codes])
        c.on_unsubscribe = lambda _c, _u, mid, *_a: self.unsubacks.put(mid)
        c.on_disconnect = lambda *_a: setattr(self, "disconnected", True)
        if self.will:
            c.will_set(self.will[0], self.will[1], self.will[2], self.will[3])
        if self.username is not None:
            c.username_pw_set(self.username, self.password)
        if self.tls_ca:
            c.tls_set(ca_certs=self.tls_ca)

    def connect(self, expect: int | None = 0) -> tuple[int, bool]:
        """Connect and wait for CONNACK; returns (return code, session present)."""
        c = self.client
        if expect:
            c.reconnect_delay_set(60, 120)  # a refused client must not retry during the test
        c.connect("127.0.0.1", self.port, keepalive=self.keepalive)
        c.loop_start()
        rc, present = self.connack.get(timeout=DEADLINE)
        if expect is not None:
            assert rc == expect, f"CONNACK {rc}, expected {expect}"
        return rc, present

    def subscribe(self, *topics: tuple[str, int]) -> list[int]:
        """Subscribe and wait for SUBACK; returns the granted codes."""
        self.client.subscribe(list(topics))
        return self.subacks.get(timeout=DEADLINE)

    def unsubscribe(self, topic: str) -> None:
        """Unsubscribe and wait for UNSUBACK."""
        rc, mid = self.client.unsubscribe(topic)
        assert rc == 0
        assert self.unsubacks.get(timeout=DEADLINE) == mid

    def publish(self, topic: str, payload: bytes, qos: int = 0, retain: bool = False) -> None:
        """Publish and wait until paho has finished the QoS handshake."""
        info = self.client.publish(topic, payload, qos, retain)
        info.wait_for_publish(DEADLINE)
        assert info.is_published()

    def expect(self, n: int = 1, timeout: float = DEADLINE) -> list[Received]:
        """The next ``n`` messages (fails when they do not arrive within ``timeout``)."""
        out = []
        for i in range(n):
            try:
                out.append(self.messages.get(timeout=timeout))
            except queue.Empty:
                raise AssertionError(f"got {i} of {n} messages: {out[-3:]}") from None
        return out

    def until_marker(self, marker_topic: str, payload: bytes | None = None) -> list[Received]:
        """Every message received before the one on ``marker_topic`` (with ``payload``), which must come."""
        out = []
        while True:
            m = self.expect(1)[0]
            if m.topic == marker_topic and (payload is None or m.payload == payload):
                return out
            out.append(m)

    def disconnect(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()

    def kill(self) -> None:
        """End the TCP connection without DISCONNECT (an abnormal end: the will is due)."""
        self.client.loop_stop()
        sock = self.client.socket()
        if sock is not None:
            sock.shutdown(socket.SHUT_RDWR)
            sock.close()


@pytest.fixture
def paho_factory() -> Iterator[Callable[..., Paho]]:
    """Make paho clients; all disconnected at teardown."""
    made: list[Paho] = []

    def make(port: int, **kw: Any) -> Paho:
        p = Paho(port, **kw)
        made.append(p)
        return p

    yield make
    for p in made:
        try:
            p.client.disconnect()
            p.client.loop_stop()
        except Exception:
            pass


class Raw:
    """A raw TCP client for byte-level tests: send anything, read packets, see when the broker closes."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.sock = socket.create_connection((host, port), timeout=DEADLINE)
        self.dec = codec.StreamDecoder()
        self.pending: list[codec.Packet] = []

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def send_packet(self, p: codec.Packet) -> None:
        self.send(codec.encode(p))

    def connect(self, client_id: str, clean: bool = True, keep_alive: int = 60, **kw: Any) -> codec.Connack:
        self.send_packet(codec.Connect(client_id=client_id, clean_session=clean, keep_alive=keep_alive, **kw))
        ack = self.read()
        assert isinstance(ack, codec.Connack), ack
        return ack

    def read(self, timeout: float = DEADLINE) -> codec.Packet:
        """The next packet from the broker (fails on timeout or close)."""
        end = time.monotonic() + timeout
        while not self.pending:
            self.sock.settimeout(max(0.01, end - time.monotonic()))
            data = self.sock.recv(65536)
            if not data:
                raise ConnectionError("closed by the broker")
            self.pending += self.dec.feed(data)
        return self.pending.pop(0)

    def closed_by_broker(self, timeout: float = DEADLINE) -> bool:
        """True once the broker closed the connection (reading and discarding anything it sent)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.sock.settimeout(max(0.01, end - time.monotonic()))
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except ConnectionResetError:
                return True
            if not data:
                return True
        return False

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def raw_factory() -> Iterator[Callable[..., Raw]]:
    made: list[Raw] = []

    def make(port: int) -> Raw:
        r = Raw(port)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()
