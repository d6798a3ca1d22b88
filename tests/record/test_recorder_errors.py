"""The recorder against brokers that refuse, stay silent, or send more than it may queue; and its disk errors.

The refusing brokers are a few lines of MQTT 3.1.1 on 127.0.0.1 written here from the spec (CONNACK return
codes, SUBACK 0x80), independent of the recorder's code.
"""

from __future__ import annotations

import errno
import socket
import threading
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest

from ferhal.bus.url import parse_url
from ferhal.record.reader import read_session
from ferhal.record.recorder import BackgroundRecording, Recorder, RecordError, status_line
from ferhal.record.writer import SessionWriter


class TinyBroker:
    """Accepts one client; answers CONNECT with ``connack`` (None: never answers) and SUBSCRIBE with ``suback``."""

    def __init__(self, connack: int | None, suback: int = 0x01) -> None:
        self.connack, self.suback = connack, suback
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.sock.settimeout(20)
        self.port = self.sock.getsockname()[1]
        self.connect_packet = b""
        self.subscribed = threading.Event()
        self._conns: list[socket.socket] = []
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _read_packet(self, c: socket.socket) -> tuple[int, bytes]:
        head = c.recv(1)
        if not head:
            raise EOFError
        length, mult = 0, 1
        for _ in range(4):
            b = c.recv(1)[0]
            length += (b & 0x7F) * mult
            mult *= 128
            if not b & 0x80:
                break
        body = b""
        while len(body) < length:
            chunk = c.recv(length - len(body))
            if not chunk:
                raise EOFError
            body += chunk
        return head[0] >> 4, body

    def _serve(self) -> None:
        try:
            c, _ = self.sock.accept()
        except OSError:
            return
        self._conns.append(c)
        c.settimeout(20)
        try:
            for _ in range(10):
                kind, body = self._read_packet(c)
                if kind == 1:  # CONNECT
                    self.connect_packet = body
                    if self.connack is None:
                        continue  # stay silent
                    c.sendall(bytes([0x20, 0x02, 0x00, self.connack]))
                elif kind == 8:  # SUBSCRIBE: packet id, then (filter, qos) pairs
                    filters, pos = 0, 2
                    while pos < len(body):
                        pos += 2 + int.from_bytes(body[pos:pos + 2], "big") + 1
                        filters += 1
                    c.sendall(bytes([0x90, 2 + filters]) + body[:2] + bytes([self.suback] * filters))
                    self.subscribed.set()
                elif kind == 14:  # DISCONNECT
                    return
        except (EOFError, OSError):
            return

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def close(self) -> None:
        for c in self._conns:
            try:
                c.shutdown(socket.SHUT_RDWR)  # wakes the serving thread's recv
            except OSError:
                pass
            c.close()
        self.sock.close()
        self._thread.join(timeout=10)


@pytest.fixture
def tiny() -> Iterator[type[TinyBroker]]:
    made: list[TinyBroker] = []

    class Tracked(TinyBroker):
        def __init__(self, *a, **k) -> None:
            super().__init__(*a, **k)
            made.append(self)

    yield Tracked
    for b in made:
        b.close()


def _writer(tmp_path: Path) -> SessionWriter:
    return SessionWriter(tmp_path / "s.mcap", compression="none")


def test_a_refused_connection_is_one_line_and_the_credentials_were_sent(tiny, tmp_path: Path) -> None:
    b = tiny(connack=5)  # 5: not authorized
    rec = Recorder(parse_url(f"mqtt://alice:s3cret@127.0.0.1:{b.port}"), ["ferhal/#"], _writer(tmp_path))
    with pytest.raises(RecordError) as exc:
        rec.connect(timeout=20)
    assert str(exc.value).startswith("the broker refused the connection: ") and "\n" not in str(exc.value)
    assert b"alice" in b.connect_packet and b"s3cret" in b.connect_packet
    assert b.connect_packet[7] & 0xC0 == 0xC0  # the CONNECT flags: user name and password present


def test_a_refused_subscription_names_the_topics(tiny, tmp_path: Path) -> None:
    b = tiny(connack=0, suback=0x80)
    rec = Recorder(parse_url(b.url), ["ferhal/#", "$SYS/#"], _writer(tmp_path))
    with pytest.raises(RecordError) as exc:
        rec.connect(timeout=20)
    assert str(exc.value) == "the broker refused the subscription to ferhal/#, $SYS/#"
    assert b.subscribed.is_set()


def test_a_silent_broker_is_named_after_the_timeout(tiny, tmp_path: Path) -> None:
    b = tiny(connack=None)
    rec = Recorder(parse_url(b.url), ["ferhal/#"], _writer(tmp_path))
    t0 = time.monotonic()
    with pytest.raises(RecordError) as exc:
        rec.connect(timeout=0.5)
    assert str(exc.value) == f"no answer from the broker at {parse_url(b.url)} within 0.5 s"
    assert time.monotonic() - t0 < 15


def test_background_recording_that_cannot_start_raises_and_stop_says_nothing_was_recorded(
        free_port, tmp_path: Path) -> None:
    port = free_port()
    bg = BackgroundRecording(f"mqtt://127.0.0.1:{port}", tmp_path / "session.mcap")
    with pytest.raises(RecordError) as exc:
        bg.start()
    assert f"cannot reach the broker at mqtt://127.0.0.1:{port}" in str(exc.value)
    assert bg.stop() == f"session recorded in {tmp_path / 'session.mcap'}: 0 messages, none dropped"


class _FailingWriter:
    """A writer whose disk refuses the first message with ``err``."""

    def __init__(self, path: Path, err: int) -> None:
        self.path, self.err, self.messages, self.abandoned = path, err, 0, False

    def add_received(self, *a: object) -> None:
        raise OSError(self.err, {errno.EACCES: "Permission denied", errno.ENOSPC: "No space left on device"}[self.err])

    def flush(self) -> None:
        pass

    def abandon(self) -> None:
        self.abandoned = True


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_write_errors_say_what_failed_and_a_full_disk_says_how_to_recover(broker, tmp_path: Path) -> None:
    import paho.mqtt.publish as publish

    for err, tail in ((errno.EACCES, "Permission denied"),
                      (errno.ENOSPC, "No space left on device (after 0 messages); free some space, then "
                                     f"`ferhal record --recover {tmp_path / 'x.mcap'}` makes what was written a "
                                     "complete file")):
        w = _FailingWriter(tmp_path / "x.mcap", err)
        rec = Recorder(parse_url(broker.url), ["ferhal/#"], w)  # type: ignore[arg-type]
        rec.connect(timeout=20)
        publish.single("ferhal/test/x", b"abc", hostname="127.0.0.1", port=broker.port)
        stop = threading.Event()
        guard = threading.Timer(10, stop.set)  # bounded: the error comes at the first message
        guard.start()
        try:
            with pytest.raises(RecordError) as exc:
                rec.run(stop)
        finally:
            guard.cancel()
        assert str(exc.value) == f"cannot write {tmp_path / 'x.mcap'}: {tail}"
        assert w.abandoned


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_messages_past_the_byte_bound_are_dropped_counted_and_noted_in_the_file(broker, tmp_path: Path,
                                                                                wait_for) -> None:
    import paho.mqtt.publish as publish

    w = _writer(tmp_path)
    rec = Recorder(parse_url(broker.url), ["ferhal/#"], w, max_queued_bytes=100)
    rec.connect(timeout=20)
    publish.multiple([("ferhal/test/a", b"x" * 60, 0, False), ("ferhal/test/b", b"y" * 60, 0, False)],
                     hostname="127.0.0.1", port=broker.port)
    wait_for(lambda: sum(rec.counts.received.values()) == 2, timeout=20, what="both messages received")
    line = status_line(rec.counts, w, 1.0, Counter(), 1.0)
    assert "1 DROPPED" in line and "ferhal/test/a 1.0/s" in line
    stop = threading.Event()
    stop.set()
    rec.run(stop)
    session, entries = read_session(tmp_path / "s.mcap")
    assert [(e.topic, e.data) for e in entries] == [("ferhal/test/a", b"x" * 60)]
    assert session.metadata["ferhal.recorder"] == {"dropped": "1", "dropped:ferhal/test/b": "1"}


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_a_background_recording_whose_disk_fails_says_so_when_stopped(broker, tmp_path: Path, wait_for) -> None:
    import paho.mqtt.publish as publish

    bg = BackgroundRecording(broker.url, tmp_path / "session.mcap").start()
    try:
        bg.recorder.writer = _FailingWriter(tmp_path / "session.mcap", errno.EACCES)  # type: ignore[assignment]
        publish.single("ferhal/test/x", b"abc", hostname="127.0.0.1", port=broker.port)
        wait_for(lambda: bg.error is not None, timeout=20, what="the recording thread's error")
    finally:
        line = bg.stop()
    assert line == f"recording failed: cannot write {tmp_path / 'session.mcap'}: Permission denied"
