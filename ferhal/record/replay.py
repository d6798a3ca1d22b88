"""Replay a session: retained state first, then every message at its recorded receive time (scaled by rate)."""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from ferhal.bus.topics import matches
from ferhal.errors import ConfigError
from ferhal.protocol import decode, encode

from .format import MESSAGE_ENCODING
from .reader import Entry, Reader

#: topics the protocol publishes retained (docs/PROTOCOL.md §4, DECISIONS "what a robot shows"):
#: live messages on them are republished retained too, so late subscribers see the same state
RETAINED_PATTERNS = ("ferhal/status/+", "ferhal/shown/+")


def parse_remap(specs: list[str]) -> list[tuple[str, str]]:
    """``from=to`` pairs: a topic equal to ``from``, or under ``from/``, gets ``to`` in its place."""
    out = []
    for spec in specs:
        src, sep, dst = spec.partition("=")
        if not sep or not src or not dst or "+" in src + dst or "#" in src + dst:
            raise ConfigError(f"--remap {spec!r}: expected FROM=TO, two topics (or topic prefixes) without wildcards")
        out.append((src.rstrip("/"), dst.rstrip("/")))
    return out


def remap_topic(topic: str, rules: list[tuple[str, str]]) -> str:
    """The topic after the first rule that applies (none: unchanged)."""
    for src, dst in rules:
        if topic == src:
            return dst
        if topic.startswith(src + "/"):
            return dst + topic[len(src):]
    return topic


def restamp(data: bytes, shift_us: int) -> bytes:
    """A protocol message with ``stamp`` moved by ``shift_us`` (re-encoded: unknown keys are not kept)."""
    msg = decode(data)
    return encode(msg.replace(stamp=max(0, msg.stamp + shift_us)))


def _prefetch(entries: Iterator[Entry], stop: threading.Event, depth: int = 64) -> Iterator[Entry]:
    """Read (and inflate chunks) on a thread, ``depth`` entries ahead: file work stays off the publish schedule."""
    q: queue.Queue[Entry | BaseException | None] = queue.Queue(maxsize=depth)

    def fill() -> None:
        try:
            for e in entries:
                while not stop.is_set():
                    try:
                        q.put(e, timeout=0.2)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(None)
        except BaseException as exc:  # handed to the consumer, raised there
            q.put(exc)

    t = threading.Thread(target=fill, name="ferhal-replay-read", daemon=True)
    t.start()
    while True:
        try:
            item = q.get(timeout=0.2)
        except queue.Empty:
            if stop.is_set():
                return
            continue
        if item is None:
            return
        if isinstance(item, BaseException):
            raise item
        yield item


@dataclass
class Plan:
    """What a replay will send: the retained state and the timed part's window (ns of log_time)."""

    retained: dict[str, Entry] = field(default_factory=dict)
    first: int | None = None
    last: int | None = None
    count: int = 0


class Replayer:
    """Publish a session's messages through ``publish(topic, data, retain)``; the caller owns the connection."""

    def __init__(self, path: str, publish: Callable[[str, bytes, bool], None], *, rate: float = 1.0,
                 topics: list[str] | None = None, remap: list[tuple[str, str]] | None = None,
                 start: float | None = None, end: float | None = None, restamp: bool = False,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep) -> None:
        if not rate > 0:
            raise ConfigError(f"--rate {rate}: must be positive")
        if start is not None and end is not None and end <= start:
            raise ConfigError(f"--end {end} must be after --start {start}")
        self.path = path
        self.publish = publish
        self.rate = rate
        self.topics = topics or []
        self.remap = remap or []
        self.start_s = start
        self.end_s = end
        self.restamp = restamp
        self.clock = clock
        self.sleep = sleep
        self.sent = 0
        self.errors: list[float] = []  # seconds late (+) or early (-) per timed message, for bench/record.py

    def _wanted(self, e: Entry) -> bool:
        if e.topic.startswith("$"):  # $SYS and friends belong to the broker: recorded, never republished
            return False
        return not self.topics or any(matches(p, e.topic) for p in self.topics)

    def plan(self) -> Plan:
        """First pass: the session's start, the window, and the latest retained message per topic."""
        p = Plan()
        t0 = None
        for e in Reader(self.path).entries(with_data=False):
            if t0 is None:
                t0 = e.log_time
            if not self._wanted(e):
                continue
            if e.retained:
                p.retained[e.topic] = e
                continue
            rel = (e.log_time - t0) / 1e9
            if (self.start_s is not None and rel < self.start_s) or (self.end_s is not None and rel > self.end_s):
                continue
            p.first = e.log_time if p.first is None else min(p.first, e.log_time)
            p.last = e.log_time if p.last is None else max(p.last, e.log_time)
            p.count += 1
        self._t0 = t0
        return p

    def _retained_entries(self, plan: Plan) -> Iterator[Entry]:
        keep = {(e.topic, e.log_time) for e in plan.retained.values()}
        for e in Reader(self.path).entries():
            if e.retained and (e.topic, e.log_time) in keep:
                yield e

    def run(self, stop: threading.Event, *, loop: bool = False,
            progress: Callable[[float, float, int], None] | None = None, progress_every: float = 1.0) -> int:
        """Replay (again and again with ``loop``) until done or ``stop``; returns the messages sent."""
        plan = self.plan()
        for e in self._retained_entries(plan):  # retained state first, once
            self.publish(remap_topic(e.topic, self.remap), e.data, True)
            self.sent += 1
        if plan.first is None or plan.last is None:
            return self.sent
        total = (plan.last - plan.first) / 1e9 / self.rate
        while not stop.is_set():
            self._timed(plan, stop, total, progress, progress_every)
            if not loop:
                break
        return self.sent

    def _timed(self, plan: Plan, stop: threading.Event, total: float,
               progress: Callable[[float, float, int], None] | None, progress_every: float) -> None:
        assert plan.first is not None and plan.last is not None
        wall0 = last_progress = 0.0
        wall_ns0 = 0
        started = False
        for e in _prefetch(Reader(self.path).entries(), stop):
            if stop.is_set():
                return
            if e.retained or not self._wanted(e) or not plan.first <= e.log_time <= plan.last:
                continue
            if not started:  # the clock starts once the first message is in hand (opening and inflating take time)
                wall0 = last_progress = self.clock()
                wall_ns0 = time.time_ns()
                started = True
            due = wall0 + (e.log_time - plan.first) / 1e9 / self.rate
            while True:
                now = self.clock()
                if now >= due or stop.is_set():
                    break
                self.sleep(min(due - now, 0.2))
            if stop.is_set():
                return
            data = e.data
            if self.restamp and e.encoding == MESSAGE_ENCODING:
                out_ns = wall_ns0 + int((due - wall0) * 1e9)
                data = restamp(data, (out_ns - e.log_time) // 1000)
            topic = remap_topic(e.topic, self.remap)
            self.publish(topic, data, any(matches(p, e.topic) for p in RETAINED_PATTERNS))
            self.errors.append(self.clock() - due)
            self.sent += 1
            if progress is not None and self.clock() - last_progress >= progress_every:
                last_progress = self.clock()
                progress(last_progress - wall0, total, self.sent)
        if progress is not None:
            progress(self.clock() - wall0, total, self.sent)
