"""Liveness: a subscriber that stops reading is timed out and its will published (keep-alive counts only
what the client sends; an outgoing queue that cannot drain past write_stall_timeout ends the connection);
idle sockets that never send CONNECT cannot lock out real clients."""

from __future__ import annotations

import resource
import socket
import time

import pytest
from broker_helpers import Raw, uid, wait_for

from ferhal.broker import codec

KEEP_ALIVE = 4  # seconds; the will must arrive within 2 x keep-alive of the client going quiet


def _stalled_subscriber(port: int, flood: str, will: str, keep_alive: int) -> Raw:
    r = Raw(port)
    r.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    r.connect(uid("stall"), keep_alive=keep_alive, will_topic=will, will_payload=b"offline", will_qos=1)
    r.send_packet(codec.Subscribe(1, [(flood, 0)]))
    assert isinstance(r.read(), codec.Suback)
    return r  # ...and it never reads again


def _flood(port: int, topic: str, n: int = 160) -> Raw:
    pub = Raw(port)
    pub.connect(uid("flooder"))
    chunk = codec.encode(codec.Publish(topic, b"z" * 65536, qos=0))
    for _ in range(n):  # 10 MiB: more than the kernel buffers and the broker's write buffer hold
        pub.send(chunk)
    return pub


def _watch(port: int, topic: str) -> Raw:
    w = Raw(port)
    w.connect(uid("watch"))
    w.send_packet(codec.Subscribe(1, [(topic, 1)]))
    assert isinstance(w.read(), codec.Suback)
    return w


def _will_within(w: Raw, topic: str, deadline: float) -> float:
    start = time.monotonic()
    while True:
        left = deadline - (time.monotonic() - start)
        assert left > 0, f"no will on {topic} within {deadline} s"
        p = w.read(timeout=left)
        if isinstance(p, codec.Publish) and p.topic == topic:
            assert p.payload == b"offline"
            return time.monotonic() - start


def test_stalled_silent_subscriber_gets_its_will_out(broker) -> None:
    flood, will = uid("flood"), uid("will")
    w = _watch(broker.port, will)
    sub = _stalled_subscriber(broker.port, flood, will, KEEP_ALIVE)
    pub = _flood(broker.port, flood)
    try:
        # mosquitto 2.0.11 is the reference that it happens at all: it took about 3 x keep-alive here
        took = _will_within(w, will, 2 * KEEP_ALIVE if broker.name == "ferhal" else 5 * KEEP_ALIVE)
        assert took > 0
    finally:
        for r in (sub, pub, w):
            r.close()


def test_subscriber_that_pings_but_never_reads_is_disconnected(ferhal_factory) -> None:
    """The PINGREQs keep coming, the broker's queue to it cannot drain: write_stall_timeout ends it."""
    b = ferhal_factory()
    flood, will = uid("flood"), uid("will")
    w = _watch(b.port, will)
    sub = _stalled_subscriber(b.port, flood, will, KEEP_ALIVE)
    pub = _flood(b.port, flood)
    start = time.monotonic()
    try:
        got = None
        while got is None and time.monotonic() - start < 2 * KEEP_ALIVE:
            try:
                sub.send(codec.encode(codec.Pingreq()))
            except OSError:
                break  # closed by the broker
            w.sock.settimeout(0.5)
            try:
                data = w.sock.recv(65536)
            except TimeoutError:
                continue
            for p in w.dec.feed(data):
                if isinstance(p, codec.Publish) and p.topic == will:
                    got = p
        if got is None:
            got = w.read(timeout=max(0.01, 2 * KEEP_ALIVE - (time.monotonic() - start)))
        assert isinstance(got, codec.Publish) and got.topic == will and got.payload == b"offline"
        assert "write stall" in b.log_text()
    finally:
        for r in (sub, pub, w):
            r.close()


def test_write_stall_timeout_config(ferhal_factory) -> None:
    """An explicit [limits] write_stall_timeout applies also to clients without a keep-alive."""
    b = ferhal_factory("[limits]\nwrite_stall_timeout = 2.0\n")
    flood, will = uid("flood"), uid("will")
    w = _watch(b.port, will)
    sub = _stalled_subscriber(b.port, flood, will, 0)  # keep-alive 0: only the stall bound can end it
    pub = _flood(b.port, flood)
    try:
        _will_within(w, will, 10.0)
    finally:
        for r in (sub, pub, w):
            r.close()


@pytest.mark.parametrize("text", ["[limits]\nwrite_stall_timeout = 0\n", "[limits]\nmax_pending = 0\n"])
def test_bad_liveness_limits_are_config_errors(tmp_path, text: str) -> None:
    import subprocess

    from broker_helpers import broker_command

    cfg = tmp_path / "b.toml"
    cfg.write_text(text)
    r = subprocess.run(broker_command() + ["--config", str(cfg), "--port", "0"], capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_idle_sockets_do_not_lock_out_a_real_client(ferhal_factory) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < 1400:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, 4096), hard))
    b = ferhal_factory()
    idle: list[socket.socket] = []
    try:
        for _ in range(1100):
            idle.append(socket.create_connection(("127.0.0.1", b.port), timeout=10))
        # a generous deadline for a loaded 2-core CI machine, still well under the 5 s connect_timeout after
        # which idle sockets would be dropped anyway (a lock-out would show as a wait of at least that)
        limit = 3.0
        for _attempt in range(3):
            start = time.monotonic()
            r = Raw(b.port)
            r.sock.settimeout(limit)
            r.send_packet(codec.Connect(client_id=uid("real"), keep_alive=30))
            ack = r.read(timeout=max(0.01, limit - (time.monotonic() - start)))
            assert ack == codec.Connack(0, False), ack
            assert time.monotonic() - start < limit
            r.close()
    finally:
        for s in idle:
            s.close()
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


def test_pending_connection_cannot_announce_a_huge_connect(ferhal_factory) -> None:
    """Before CONNECT the packet bound is what a CONNECT can hold (327,700 bytes), not max_packet_size (16 MiB),
    so max_pending idle connections can hold at most max_pending x 320 KiB."""
    b = ferhal_factory()
    r = Raw(b.port)
    r.send(b"\x10" + codec.encode_remaining_length(1 << 20) + b"\x00\x04MQTT")  # a 1 MiB "CONNECT"
    assert r.closed_by_broker()
    assert "over the limit 327700" in b.log_text()
    ok = Raw(b.port)
    assert ok.connect(uid("ok")).return_code == 0  # a real CONNECT is not affected
    for c in (r, ok):
        c.close()


def test_idle_sockets_do_not_evict_a_client_whose_password_is_being_checked(ferhal_factory, tmp_path) -> None:
    """A client that sent its CONNECT is no longer "pending": while its scrypt check runs (about 0.1 s),
    max_pending newer idle sockets used to close it as the oldest pending connection."""
    from ferhal.broker.auth import set_password

    users = tmp_path / "users.txt"
    set_password(users, "alice", "wonderland")
    b = ferhal_factory(f'[auth]\nusers_file = "{users.name}"\n\n[limits]\nmax_pending = 8\n')
    idle: list[socket.socket] = []
    r = Raw(b.port)
    try:
        r.send_packet(codec.Connect(client_id=uid("auth"), keep_alive=30, username="alice", password=b"wonderland"))
        wait_for(lambda: "'alice': checking the password" in b.log_text(), what="the password check to start")
        for _ in range(40):  # five times max_pending, opened while the password check runs
            idle.append(socket.create_connection(("127.0.0.1", b.port), timeout=10))
        assert r.read() == codec.Connack(0, False)
        assert "connections without CONNECT, closing the oldest" in b.log_text()  # the idle ones were evicted
    finally:
        r.close()
        for s in idle:
            s.close()


def test_password_checks_in_flight_are_bounded(ferhal_factory, tmp_path) -> None:
    """A CONNECT being authenticated leaves the pending set, so checks in flight have their own bound
    (max_pending): beyond it CONNACK 0x03, instead of an unbounded queue of scrypt jobs."""
    from ferhal.broker.auth import hash_password

    slow = hash_password(b"wonderland", n=1 << 16)  # about four times the default cost: a check that lasts
    (tmp_path / "users.txt").write_text(f"alice:{slow.format()}\n")
    b = ferhal_factory('[auth]\nusers_file = "users.txt"\n\n[limits]\nmax_pending = 1\n')
    first = Raw(b.port)
    second = None
    try:
        first.send_packet(codec.Connect(client_id=uid("a1"), keep_alive=30, username="alice", password=b"wonderland"))
        wait_for(lambda: "'alice': checking the password" in b.log_text(), what="the first password check")
        second = Raw(b.port)  # the only pending connection now: the first one is being authenticated
        second.send_packet(codec.Connect(client_id=uid("a2"), keep_alive=30, username="alice", password=b"guess"))
        assert second.read() == codec.Connack(3, False)
        assert first.read() == codec.Connack(0, False)
        assert "1 password checks already running" in b.log_text()
    finally:
        first.close()
        if second is not None:
            second.close()
