"""Broker state without I/O: messages, sessions (queues, in-flight), subscription index, retained store."""

from __future__ import annotations

import itertools
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any

from ferhal.broker.codec import encode_publish, encode_remaining_length, encode_string
from ferhal.broker.subtree import SubscriptionTree
from ferhal.broker.topics import has_wildcard, matches


class Message:
    """One application message as routed inside the broker (topic pre-encoded once for every subscriber)."""

    __slots__ = ("topic", "topic_bytes", "payload", "qos", "retain", "_qos0_packet", "_heads")

    def __init__(self, topic: str, payload: bytes, qos: int, retain: bool = False,
                 topic_bytes: bytes | None = None) -> None:
        self.topic = topic
        self.topic_bytes = topic_bytes if topic_bytes is not None else encode_string(topic, "topic name")
        self.payload = payload
        self.qos = qos
        self.retain = retain
        self._qos0_packet: bytes | None = None
        self._heads: dict[int, bytes] | None = None

    def qos0_packet(self) -> bytes:
        """The QoS 0, retain 0 PUBLISH bytes, built once and shared by every QoS 0 subscriber."""
        p = self._qos0_packet
        if p is None:
            p = self._qos0_packet = encode_publish(self.topic_bytes, self.payload, 0, False, False, None)
        return p

    def packet(self, qos: int, retain: bool, dup: bool, pid: int | None) -> bytes:
        """PUBLISH bytes at QoS 1/2: fixed header + topic are built once per (qos, retain, dup)."""
        if not qos:
            return encode_publish(self.topic_bytes, self.payload, 0, retain, False, None)
        heads = self._heads
        if heads is None:
            heads = self._heads = {}
        key = qos << 2 | retain << 1 | dup
        head = heads.get(key)
        if head is None:
            first = 0x30 | (qos << 1) | (1 if retain else 0) | (8 if dup else 0)
            body_len = len(self.topic_bytes) + 2 + len(self.payload)
            head = heads[key] = bytes((first,)) + encode_remaining_length(body_len) + self.topic_bytes
        assert pid is not None
        return b"".join((head, pid.to_bytes(2, "big"), self.payload))


@dataclass(slots=True)
class Delivery:
    """A message waiting to go to one client, at the QoS granted for it."""

    message: Message
    qos: int
    retain: bool = False
    rid: int = 0  # its row in the persistence store (0: not stored)
    pid: int = 0  # packet id once sent (QoS 1/2)
    state: str = "queued"  # "queued", "publish" (sent, awaiting PUBACK/PUBREC), "pubrel" (awaiting PUBCOMP)


@dataclass(slots=True)
class Inflight:
    """An outbound QoS 1/2 message sent and not yet fully acknowledged."""

    delivery: Delivery
    state: str  # "publish" (awaiting PUBACK/PUBREC) or "pubrel" (PUBREL sent, awaiting PUBCOMP)


@dataclass
class Session:
    """What the broker keeps for one client id: subscriptions, queued and in-flight messages."""

    client_id: str
    clean: bool
    max_queued: int = 1000
    max_inflight: int = 20
    subscriptions: dict[str, int] = field(default_factory=dict)
    queue: deque[Delivery] = field(default_factory=deque)
    inflight: OrderedDict[int, Inflight] = field(default_factory=OrderedDict)
    incoming_qos2: set[int] = field(default_factory=set)  # packet ids received, PUBREL not yet seen
    connection: Any = None
    stored: bool = False  # kept in the persistence store (a persistent session with persistence on)
    dropped: int = 0
    _qos0_queued: int = 0
    _next_id: Any = field(default_factory=lambda: itertools.cycle(range(1, 65536)))

    def enqueue(self, d: Delivery) -> int:
        """Queue a delivery; when full drop the oldest QoS 0 (else ``d``); return how many were dropped."""
        q = self.queue
        if len(q) >= self.max_queued:
            if not self._qos0_queued:
                self.dropped += 1
                return 1
            for i, old in enumerate(q):
                if old.qos == 0:
                    del q[i]
                    self._qos0_queued -= 1
                    break
            self.dropped += 1
            q.append(d)
            if d.qos == 0:
                self._qos0_queued += 1
            return 1
        q.append(d)
        if d.qos == 0:
            self._qos0_queued += 1
        return 0

    def popleft(self) -> Delivery:
        """Take the oldest queued delivery."""
        d = self.queue.popleft()
        if d.qos == 0:
            self._qos0_queued -= 1
        return d

    def next_packet_id(self) -> int:
        """A packet id not in use by an in-flight message."""
        for _ in range(65535):
            pid: int = next(self._next_id)
            if pid not in self.inflight:
                return pid
        raise RuntimeError("no free packet identifier")  # impossible while max_inflight < 65535

    def publish_packet(self, d: Delivery, pid: int | None, dup: bool = False) -> bytes:
        """Encode the PUBLISH for a delivery."""
        m = d.message
        if d.qos == 0 and not d.retain:
            return m.qos0_packet()
        return m.packet(d.qos, d.retain, dup, pid)


class SubscriptionIndex:
    """Filters -> {client id: granted QoS}: a subscription tree, with a cache of recent topics' results."""

    #: cached topics at most, and client entries over all of them (a result can name every client)
    MAX_CACHED_TOPICS = 10_000
    MAX_CACHED_ENTRIES = 100_000

    def __init__(self) -> None:
        self._tree = SubscriptionTree()
        self._cache: dict[str, dict[str, int]] = {}
        self._cached = 0  # client entries in the cache

    def _clear(self) -> None:
        self._cache.clear()
        self._cached = 0

    def add(self, topic_filter: str, client_id: str, qos: int) -> None:
        """Add or replace one client's subscription."""
        self._tree.add(topic_filter, client_id, qos)
        self._clear()

    def remove(self, topic_filter: str, client_id: str) -> bool:
        """Remove a subscription; True when it existed."""
        if self._tree.remove(topic_filter, client_id):
            self._clear()
            return True
        return False

    def match(self, topic: str) -> dict[str, int]:
        """Client id -> maximum granted QoS over all of its matching filters (one delivery per client)."""
        hit = self._cache.get(topic)
        if hit is not None:
            return hit
        out = self._tree.match(topic)
        if len(self._cache) >= self.MAX_CACHED_TOPICS or self._cached + len(out) > self.MAX_CACHED_ENTRIES:
            self._clear()
        self._cache[topic] = out
        self._cached += len(out)
        return out

    def __len__(self) -> int:
        return len(self._tree)


class RetainedStore:
    """The last retained message per topic (an empty payload clears it, spec MQTT-3.3.1-10/11)."""

    def __init__(self, max_messages: int = 100_000) -> None:
        self.max_messages = max_messages
        self._by_topic: dict[str, Message] = {}

    def put(self, message: Message) -> bool:
        """Store, replace or clear; False when the store is full and the message was not kept."""
        if not message.payload:
            self._by_topic.pop(message.topic, None)
            return True
        if message.topic not in self._by_topic and len(self._by_topic) >= self.max_messages:
            return False
        self._by_topic[message.topic] = message
        return True

    def matching(self, topic_filter: str) -> list[Message]:
        """Retained messages whose topics match the filter."""
        if not has_wildcard(topic_filter):
            m = self._by_topic.get(topic_filter)
            return [m] if m else []
        return [m for t, m in self._by_topic.items() if matches(topic_filter, t)]

    def __len__(self) -> int:
        return len(self._by_topic)
