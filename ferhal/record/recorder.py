"""The live recorder: paho's network thread queues what arrives, one writer thread chunks it to disk.

The queue is bounded in messages and bytes; a message that does not fit is dropped and counted per
topic (the status line and the final line say so). Chunks are closed at least every
``flush_interval`` seconds, so a SIGKILL loses at most that much.
"""

from __future__ import annotations

import errno
import os
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

from ferhal.bus.url import BrokerURL

from .writer import SessionWriter

_DISK_ERRORS = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT}


class RecordError(Exception):
    """A runtime failure of the recorder (broker unreachable, disk full); the text is the one line to print."""


@dataclass
class Counts:
    """What the recorder has seen, for the status line (updated by both threads under one lock)."""

    received: Counter[str] = field(default_factory=Counter)
    dropped: Counter[str] = field(default_factory=Counter)
    disconnects: int = 0  # times the broker connection was lost (paho reconnects and resubscribes)
    lock: threading.Lock = field(default_factory=threading.Lock)


class Recorder:
    """Subscribe to ``topics`` on ``url`` and write everything to ``writer`` until stopped."""

    def __init__(self, url: BrokerURL, topics: list[str], writer: SessionWriter, *, flush_interval: float = 0.5,
                 max_queued: int = 20_000, max_queued_bytes: int = 128 << 20) -> None:
        self.url = url
        self.topics = topics
        self.writer = writer
        self.flush_interval = flush_interval
        self.max_queued_bytes = max_queued_bytes
        self.counts = Counts()
        self._queue: queue.Queue[tuple[str, bytes, bool, int] | None] = queue.Queue(maxsize=max_queued)
        self._queued_bytes = 0
        self._subscribed = threading.Event()
        self._connect_error: str | None = None
        self._client = mqtt.Client(callback_api_version=CallbackAPIVersion.VERSION2, clean_session=True,
                                   protocol=mqtt.MQTTv311)
        if url.username is not None:
            self._client.username_pw_set(url.username, url.password)
        if url.tls:
            self._client.tls_set(ca_certs=url.ca_file)
        self._client.on_connect = self._on_connect
        self._client.on_subscribe = self._on_subscribe
        self._client.on_message = self._on_message
        self._client.on_disconnect = self._on_disconnect
        self._closing = False

    # -- network thread ----------------------------------------------------------------------

    def _on_connect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any, props: Any) -> None:
        if reason.is_failure:
            self._connect_error = f"the broker refused the connection: {reason}"
            self._subscribed.set()
            return
        client.subscribe([(t, 1) for t in self.topics])

    def _on_disconnect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any, props: Any) -> None:
        if not self._closing:
            with self.counts.lock:
                self.counts.disconnects += 1

    def _on_subscribe(self, client: mqtt.Client, userdata: Any, mid: int, codes: Any, props: Any) -> None:
        bad = [t for t, c in zip(self.topics, codes, strict=False) if c.is_failure]
        if bad:
            self._connect_error = f"the broker refused the subscription to {', '.join(bad)}"
        self._subscribed.set()

    def _on_message(self, client: mqtt.Client, userdata: Any, msg: mqtt.MQTTMessage) -> None:
        now = time.time_ns()
        payload = bytes(msg.payload)
        topic = msg.topic
        with self.counts.lock:
            self.counts.received[topic] += 1
            if self._queued_bytes + len(payload) > self.max_queued_bytes:
                self.counts.dropped[topic] += 1
                return
            try:
                self._queue.put_nowait((topic, payload, bool(msg.retain), now))
            except queue.Full:
                self.counts.dropped[topic] += 1
                return
            self._queued_bytes += len(payload)

    # -- writer (the caller's thread) -------------------------------------------------------

    def connect(self, timeout: float = 10.0) -> None:
        """Connect and subscribe; RecordError if the broker cannot be reached within ``timeout``."""
        try:
            self._client.connect(self.url.host, self.url.port, keepalive=30)
        except OSError as exc:
            raise RecordError(f"cannot reach the broker at {self.url}: {exc.strerror or exc}; start one "
                              f"(ferhal-broker) or pass --broker URL") from None
        self._client.loop_start()
        if not self._subscribed.wait(timeout):
            self._client.loop_stop()
            raise RecordError(f"no answer from the broker at {self.url} within {timeout:g} s")
        if self._connect_error:
            self._client.loop_stop()
            raise RecordError(self._connect_error)

    def run(self, stop: threading.Event, *, duration: float | None = None,
            tick: Callable[[], None] | None = None, tick_every: float = 1.0) -> None:
        """Write until ``stop`` is set or ``duration`` passes, then drain the queue; RecordError on a disk error."""
        start = time.monotonic()
        last_flush = last_tick = start
        done = False
        try:
            while True:
                now = time.monotonic()
                if not done and (stop.is_set() or (duration is not None and now - start >= duration)):
                    done = True  # stop receiving first, so the drain below ends even under a steady stream
                    self._closing = True
                    self._client.disconnect()
                    self._client.loop_stop()
                try:
                    item = self._queue.get(timeout=0.05) if not done else self._queue.get_nowait()
                except queue.Empty:
                    item = None
                    if done:
                        break
                if item is not None:
                    topic, payload, retained, log_time = item
                    with self.counts.lock:
                        self._queued_bytes -= len(payload)
                    self.writer.add_received(topic, payload, retained, log_time)
                now = time.monotonic()
                if now - last_flush >= self.flush_interval:
                    self.writer.flush()
                    last_flush = now
                if tick is not None and now - last_tick >= tick_every:
                    tick()
                    last_tick = now
            self._client.disconnect()
            self._client.loop_stop()
            with self.counts.lock:
                dropped = dict(self.counts.dropped)
            self.writer.close({"dropped": str(sum(dropped.values())),
                               **{f"dropped:{t}": str(n) for t, n in sorted(dropped.items())}})
        except OSError as exc:
            self._closing = True
            self._client.disconnect()
            self._client.loop_stop()
            self.writer.abandon()
            if exc.errno in _DISK_ERRORS:
                raise RecordError(
                    f"cannot write {self.writer.path}: {exc.strerror} (after {self.writer.messages} messages); "
                    f"free some space, then `ferhal record --recover {self.writer.path}` makes what was written "
                    f"a complete file") from None
            raise RecordError(f"cannot write {self.writer.path}: {exc.strerror or exc}") from None


def status_line(counts: Counts, writer: SessionWriter, elapsed: float, prev: Counter[str], dt: float) -> str:
    """``N msgs, X MB, D dropped | topic r/s, ...`` (rates since the previous line, busiest topics first)."""
    with counts.lock:
        received = Counter(counts.received)
        dropped = sum(counts.dropped.values())
        lost = counts.disconnects
    rates = sorted(((t, (received[t] - prev.get(t, 0)) / max(dt, 1e-6)) for t in received), key=lambda x: -x[1])
    shown = ", ".join(f"{t} {r:.1f}/s" for t, r in rates[:4])
    more = f", +{len(rates) - 4} more" if len(rates) > 4 else ""
    prev.clear()
    prev.update(received)
    drop = f"{dropped} DROPPED" if dropped else "0 dropped"
    if lost:
        drop += f", broker connection lost {lost}x (reconnecting)"
    return (f"record {elapsed:6.1f} s: {writer.messages} msgs, {writer.payload_bytes / 1e6:.2f} MB, {drop}"
            f" | {shown}{more}")


def print_status(out: TextIO, line: str) -> None:
    """A status line: rewritten in place on a terminal, one line each time otherwise."""
    if out.isatty():
        out.write("\r\x1b[K" + line[:200])
    else:
        out.write(line + "\n")
    out.flush()


__all__ = ["Recorder", "RecordError", "print_status", "status_line"]


class BackgroundRecording:
    """A recorder on its own thread (``ferhal demo --record``): start() connects, stop() closes the file."""

    def __init__(self, url: str, path: str | os.PathLike[str], topics: list[str] | None = None) -> None:
        from ferhal import __version__
        from ferhal.bus.url import parse_url

        self.path = Path(path)
        self.path.unlink(missing_ok=True)  # a link planted under this name is removed, never followed
        self.writer = SessionWriter(self.path, metadata={"broker": url, "topics": " ".join(topics or ["ferhal/#"]),
                                                         "ferhal": __version__})
        self.recorder = Recorder(parse_url(url), topics or ["ferhal/#"], self.writer)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None

    def start(self) -> BackgroundRecording:
        try:
            self.recorder.connect()
        except RecordError:
            self.writer.abandon()
            raise
        self._thread = threading.Thread(target=self._run, name="ferhal-record", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            self.recorder.run(self._stop)
        except RecordError as exc:
            self.error = str(exc)

    def stop(self) -> str:
        """Stop, close the file, and say what it holds (or what went wrong)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        if self.error:
            return f"recording failed: {self.error}"
        dropped = sum(self.recorder.counts.dropped.values())
        tail = f", DROPPED {dropped}" if dropped else ", none dropped"
        return f"session recorded in {self.path}: {self.writer.messages} messages{tail}"
