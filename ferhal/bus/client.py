"""The bus client: protocol messages over MQTT 3.1.1 with paho, reconnecting and resubscribing by itself.

One ``Bus`` is one MQTT connection. Handlers run on paho's network thread; the queue forms
(``messages``, ``latest``) hand messages to the caller's thread without ever blocking it.
"""

from __future__ import annotations

import logging
import os
import re
import secrets
import socket
import ssl
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from types import TracebackType
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion, MQTTErrorCode

from ferhal.errors import ConfigError
from ferhal.protocol import ProtocolError, State, StatusMessage, decode, encode, now_us
from ferhal.protocol.errors import FerhalError
from ferhal.protocol.limits import (
    DEFAULT_MAX_PIXELS,
    SMALL_MESSAGE_BYTES,
    SMALL_TOPICS,
    max_frame_bytes,
    topic_limit,
)
from ferhal.protocol.messages import Kind

from .queues import Latest, MessageStream
from .status import StatusClock
from .topics import check_node, check_pattern, check_topic, matches, status_topic
from .url import DEFAULT_URL, BrokerURL, parse_url

log = logging.getLogger("ferhal.bus")
paho_log = logging.getLogger("ferhal.bus.paho")


class _QuietPaho(logging.Filter):
    """paho logs an ERROR when its loop wakes after a disconnect; ferhal logs connection loss itself."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Client is not connected")


paho_log.addFilter(_QuietPaho())

Handler = Callable[[str, Any], None]
#: seconds between re-publications of a node's status (docs/DECISIONS: a heartbeat, retained)
DEFAULT_HEARTBEAT = 5.0
#: the detail of the offline status a node publishes when it closes after having been online
STOPPED = "stopped"
#: the detail of the will: the broker publishes it when the connection dies without a goodbye
WILL_DETAIL = "connection lost without a goodbye"
_STATUS_PREFIX = "ferhal/status/"
#: SUBACKs remembered for waiting subscribers (a subscriber waits only for its own packet id)
_ACK_MEMORY = 256
#: log a repeated per-message problem this often, so a flood of bad input does not flood the log
_LOG_FIRST, _LOG_EVERY = 10, 1000
#: the topic -> subscriptions cache holds at most this many topics and this many topic bytes
_CACHE_TOPICS, _CACHE_BYTES = 4096, 1 << 20
#: topics longer than this are matched every time, never cached
_CACHE_TOPIC_MAX = 1024
#: incoming QoS 2 messages paho may hold while waiting for the broker's PUBREL
_MAX_QOS2_PENDING = 64
#: bytes read from the socket at once (paho asks for the whole rest of a packet)
_RECV_CHUNK = 1 << 20


def _guarded(method: Callable[..., None]) -> Callable[..., None]:
    """Wrap a paho callback so a bug in it is logged instead of killing paho's network thread."""

    def wrapper(self: Bus, *args: Any) -> None:
        try:
            method(self, *args)
        except Exception:
            log.exception("internal error in %s; the bus carries on", method.__name__)

    wrapper.__name__ = method.__name__
    wrapper.__doc__ = method.__doc__
    return wrapper


class BusError(FerhalError, ConnectionError):
    """The broker cannot be reached, refused us, or the bus is already closed."""


@dataclass(frozen=True)
class BusStats:
    """Counters of one bus (a snapshot); ``stats.undecodable`` or ``stats["undecodable"]``."""

    received: int = 0
    undecodable: int = 0
    handler_errors: int = 0
    dropped: int = 0
    oversized: int = 0
    qos_dropped: int = 0
    published: int = 0
    publish_failed: int = 0
    connects: int = 0
    disconnects: int = 0

    def __getitem__(self, name: str) -> int:
        return int(getattr(self, name))

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict."""
        return asdict(self)


#: a handler subscribed with ``with_retain=True``: (topic, message, retained)
RetainHandler = Callable[[str, Any, bool], None]


class Subscription:
    """One handler on one topic filter; ``cancel()`` ends it (unsubscribing when it was the last)."""

    def __init__(
        self, bus: Bus, pattern: str, handler: Handler | RetainHandler, qos: int, raw: bool, with_retain: bool = False
    ) -> None:
        self.bus = bus
        self.pattern = pattern
        self.handler = handler
        self.qos = qos
        self.raw = raw
        self.with_retain = with_retain

    def cancel(self) -> None:
        """Stop calling the handler; idempotent."""
        self.bus.unsubscribe(self)

    def __repr__(self) -> str:
        return f"Subscription({self.pattern!r}, raw={self.raw})"


class _GuardedClient(mqtt.Client):
    """paho's client with an incoming size limit and a QoS check (paho has neither).

    A packet whose remaining length is over ``max_packet`` is read in 1 MiB pieces and thrown away
    as it arrives (the connection stays up); a PUBLISH above the QoS ferhal subscribed with is
    dropped before paho acknowledges or parks it. Both reach into paho 2.x's packet reader
    (``_sock_recv``, ``_in_packet``, ``_handle_publish``); the Bus checks again in on_message.
    """

    max_packet: int = 1 << 28
    on_refused: Callable[[str, int, bytes], None] | None = None
    allowed_qos: Callable[[bytes], int] | None = None

    def _sock_recv(self, bufsize: int) -> bytes:
        pkt = self._in_packet
        if not pkt["have_remaining"] or pkt["remaining_length"] <= self.max_packet:
            return super()._sock_recv(min(bufsize, _RECV_CHUNK))
        if not pkt.get("ferhal_refused"):
            pkt["ferhal_refused"] = True
            if self.on_refused is not None:
                self.on_refused("oversized", pkt["remaining_length"], bytes((pkt["command"],)))
        pkt["packet"] = bytearray()  # what was read of it so far: gone
        data = super()._sock_recv(min(bufsize, _RECV_CHUNK))
        if data and len(data) >= pkt["to_process"]:
            # the last piece: paho now handles "an empty PINGRESP", which changes nothing
            pkt["command"], pkt["remaining_length"] = 0xD0, 0
        return data

    def _handle_publish(self) -> MQTTErrorCode:
        pkt = self._in_packet
        qos = (pkt["command"] & 0x06) >> 1
        if qos:
            body = pkt["packet"]
            topic = bytes(body[2 : 2 + int.from_bytes(body[0:2], "big")])
            allowed = self.allowed_qos(topic) if self.allowed_qos is not None else 2
            if qos > allowed or (qos == 2 and len(self._in_messages) >= _MAX_QOS2_PENDING):
                if self.on_refused is not None:
                    self.on_refused("qos", qos, topic)
                return MQTTErrorCode.MQTT_ERR_SUCCESS  # not acknowledged, not parked, not delivered
        return super()._handle_publish()


class Bus:
    """A connection to an MQTT broker speaking protocol v1; make one with :func:`connect`."""

    def __init__(
        self,
        url: BrokerURL,
        *,
        node: str | None = None,
        keepalive: int = 30,
        client_id: str | None = None,
        ca_file: str | None = None,
        reconnect_min: float = 0.5,
        reconnect_max: float = 30.0,
        queue_size: int = 1000,
        max_queued: int = 10_000,
        heartbeat: float | None = DEFAULT_HEARTBEAT,
        max_pixels: int = DEFAULT_MAX_PIXELS,
        clean_session: bool = True,
    ) -> None:
        self.url = url
        #: False: the broker keeps this client's subscriptions and QoS 1/2 messages while it is away
        #: (MQTT 3.1.1 §3.1.2.4); needs a fixed ``client_id``, and the subscriptions made before connecting,
        #: or the kept messages arrive before their handler (the broker bridge does both)
        self.clean_session = clean_session
        #: seconds between re-publications of the node's status (None: never)
        self.heartbeat = float(heartbeat) if heartbeat else None
        #: frames of more pixels are refused; every other topic's payloads are bounded by size
        self.max_pixels = max_pixels
        #: the largest payload accepted on any topic (a frame within the pixel budget)
        self.max_payload = max_frame_bytes(max_pixels)
        self.node = check_node(node) if node is not None else None
        self.queue_size = queue_size
        self._keepalive = keepalive
        self._lock = threading.RLock()
        self._subs: list[Subscription] = []
        self._sinks: set[MessageStream | Latest] = set()
        self._counts: dict[str, int] = dict.fromkeys(BusStats.__dataclass_fields__, 0)
        self._acks: OrderedDict[int, list[Any]] = OrderedDict()
        self._ack_cond = threading.Condition(self._lock)
        self._connack = threading.Event()
        self._connack_error: str | None = None
        self._connected = threading.Event()
        self._closed = False
        self._goodbye = STOPPED  # the detail close() leaves (also said by a reconnect that races close())
        self._clock = StatusClock()
        self._status: tuple[int, str] | None = None
        #: whether this node ever said it is online: a node that never was leaves no status behind
        self._was_online = False
        self._stop_beat = threading.Event()
        #: publishes not yet handed to the socket (QoS 0) or acknowledged (QoS 1/2), flushed by close()
        self._pending: deque[mqtt.MQTTMessageInfo] = deque()
        #: QoS 0 packets are written in order: the last one out means all are out
        self._last_qos0: mqtt.MQTTMessageInfo | None = None
        #: topic -> the subscriptions it matches; cleared whenever the subscriptions change
        self._match_cache: dict[str, list[Subscription]] = {}
        self._cache_bytes = 0
        self._refusals = 0
        #: called as fn(topic, size, reason) for each payload a subscription matched but the bus dropped
        #: (over its topic's size limit, or undecodable), so a tool can say what it did not get
        self.drop_listeners: list[Callable[[str, int, str], None]] = []
        #: SUBSCRIBE packet id -> its filters, and each filter's QoS as the broker granted it
        self._sub_filters: OrderedDict[int, list[str]] = OrderedDict()
        self._granted: dict[str, int] = {}

        self._ca: str | None = None
        if url.tls:
            self._ca = ca_file or url.ca_file
            if self._ca is not None and not os.path.isfile(self._ca):
                raise ConfigError(f"CA file {self._ca!r} for {url} does not exist")
        elif ca_file is not None:
            raise ConfigError(f"ca_file {ca_file!r} given for {url}: a CA file needs an mqtts:// URL")
        self._client = self._new_client(client_id or _client_id(self.node), clean_session)
        # QoS 1/2 publishes wait in paho while the connection is down; paho's default is no bound
        self._client.max_queued_messages_set(max_queued)
        self._client.reconnect_delay_set(min_delay=reconnect_min, max_delay=reconnect_max)  # type: ignore[arg-type]
        self._client.on_pre_connect = self._on_pre_connect
        self._client.on_socket_open = _no_delay
        self._client.on_connect = self._on_connect
        self._client.on_connect_fail = self._on_connect_fail
        self._client.on_disconnect = self._on_disconnect
        self._client.on_message = self._on_message
        self._client.on_subscribe = self._on_subscribe
        self._update_max_packet()
        self._client.on_refused = self._on_refused
        self._client.allowed_qos = self._allowed_qos

    def _new_client(self, client_id: str, clean_session: bool = True) -> _GuardedClient:
        """A paho client for this bus's URL (credentials, TLS), not yet connected."""
        client = _GuardedClient(
            callback_api_version=CallbackAPIVersion.VERSION2,
            client_id=client_id,
            clean_session=clean_session,
            protocol=mqtt.MQTTv311,
        )
        if paho_log.isEnabledFor(logging.DEBUG):  # paho logs every packet: costly when nobody reads it
            client.enable_logger(paho_log)
        if self.url.username is not None:
            client.username_pw_set(self.url.username, self.url.password)
        if self.url.tls:
            client.tls_set(ca_certs=self._ca, cert_reqs=ssl.CERT_REQUIRED)
        return client

    # -- connection ------------------------------------------------------------------------

    def _start(self, timeout: float) -> None:
        """Connect and wait for CONNACK; BusError when the broker is unreachable or refuses."""
        self._client.connect_timeout = timeout
        try:
            self._client.connect(self.url.host, self.url.port, keepalive=self._keepalive)
        except socket.gaierror as exc:
            raise BusError(f"cannot resolve broker host {self.url.host!r} of {self.url}: {exc}") from None
        except ssl.SSLError as exc:
            raise BusError(f"TLS handshake with broker {self.url} failed: {exc}") from None
        except (OSError, TimeoutError) as exc:
            reason = exc.strerror or str(exc) or type(exc).__name__
            raise BusError(f"cannot reach broker {self.url}: {reason}") from None
        self._client.loop_start()
        if not self._connack.wait(timeout):
            self._abort()
            raise BusError(f"broker {self.url} did not answer CONNECT within {timeout:g} s")
        if self._connack_error is not None:
            self._abort()
            raise BusError(f"broker {self.url} refused the connection: {self._connack_error}")
        if self.node is not None:
            # seq continues after whatever another process left on our status topic (StatusClock)
            try:
                self.subscribe(status_topic(self.node), self._observe_status, timeout=timeout)
            except BusError as exc:  # a broker whose ACL forbids it: seq then follows the clock alone
                log.debug("not reading back %s: %s", status_topic(self.node), exc)
            if self.heartbeat:
                threading.Thread(target=self._beat, name=f"status heartbeat {self.node}", daemon=True).start()

    def _abort(self) -> None:
        self._closed = True
        self._stop_beat.set()
        self._client.disconnect()
        self._client.loop_stop()

    @property
    def connected(self) -> bool:
        """Whether the connection is up right now (it comes back by itself after a loss)."""
        return self._connected.is_set()

    def wait_connected(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for the connection to be up; True if it is."""
        return self._connected.wait(timeout)

    def _on_network_thread(self) -> bool:
        """Whether we are inside a paho callback, where waiting for the network would deadlock."""
        return threading.current_thread() is self._client._thread

    @_guarded
    def _on_pre_connect(self, client: mqtt.Client, userdata: Any) -> None:
        # The will is fixed at CONNECT, so each (re)connect gets a fresh offline message.
        if self.node is not None:
            will = self._status_message(0, WILL_DETAIL)
            client.will_set(status_topic(self.node), _payload(will), qos=1, retain=True)

    @_guarded
    def _on_connect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any, props: Any) -> None:
        if reason.is_failure:
            self._connack_error = str(reason)
            log.error("broker %s refused the connection: %s", self.url, reason)
            self._connack.set()
            return
        self._connack_error = None
        # Connected first, snapshot second: a subscribe() racing this either sees the connection
        # (and subscribes itself) or is in the snapshot; at worst the filter is sent twice.
        self._connected.set()
        with self._lock:
            self._counts["connects"] += 1
            patterns = self._patterns()
            status = self._status
        if self._counts["connects"] > 1:
            log.info("reconnected to %s; resubscribing %d filter(s)", self.url, len(patterns))
        if patterns:
            rc, mid = client.subscribe(list(patterns.items()))
            self._remember_filters(mid, list(patterns))
        with self._lock:  # as the heartbeat: a reconnect racing close() must not put "online" back after it
            if status is not None and self.node is not None:
                if not self._closed:
                    self._publish_status(*status)
                elif self._was_online:  # close() found the connection down and could not say goodbye: say it now
                    self._publish_status(0, self._goodbye)
        self._connack.set()

    @_guarded
    def _on_connect_fail(self, client: mqtt.Client, userdata: Any) -> None:
        log.debug("connecting to %s failed; retrying with backoff", self.url)

    @_guarded
    def _on_disconnect(self, client: mqtt.Client, userdata: Any, flags: Any, reason: Any, props: Any) -> None:
        was = self._connected.is_set()
        self._connected.clear()
        if was:
            with self._lock:
                self._counts["disconnects"] += 1
            if not self._closed:
                log.warning("lost the connection to %s (%s); reconnecting", self.url, reason)

    # -- publishing ------------------------------------------------------------------------

    def publish(self, topic: str, message: Any, qos: int = 0, retain: bool = False) -> bool:
        """Publish a protocol message (encoded here) or raw bytes; False if it could not be sent now.

        QoS 0 messages published while the connection is down are dropped (and counted);
        QoS 1/2 messages wait in paho's queue and go out after the reconnect (at most
        ``max_queued`` unacknowledged ones: beyond that this returns False, counted).
        """
        if self._closed:
            raise BusError(f"bus to {self.url} is closed: cannot publish on {topic!r}")
        check_topic(topic)
        if qos not in (0, 1, 2):
            raise ConfigError(f"qos {qos!r} is invalid: MQTT QoS is 0, 1 or 2")
        payload = _payload(message)
        info = self._client.publish(topic, payload, qos=qos, retain=retain)
        if qos > 0 and info.rc == MQTTErrorCode.MQTT_ERR_NO_CONN:
            # paho queued it and sends it after the reconnect; left at NO_CONN, its is_published()
            # raises RuntimeError for ever, which made every later QoS 1/2 publish and close() raise
            info.rc = MQTTErrorCode.MQTT_ERR_SUCCESS
        ok = info.rc == MQTTErrorCode.MQTT_ERR_SUCCESS
        with self._lock:
            self._counts["published" if ok else "publish_failed"] += 1
            if qos > 0 and ok:
                self._track(info)
            elif ok:
                self._last_qos0 = info
        return ok

    def _track(self, info: mqtt.MQTTMessageInfo) -> None:
        """Remember a publish until it is out, so close() can flush (caller holds the lock)."""
        pending = self._pending
        while pending and pending[0].is_published():
            pending.popleft()
        pending.append(info)
        if len(pending) > 100_000:  # a broker that never acknowledges must not grow this forever
            pending.popleft()

    def flush(self, timeout: float = 2.0) -> bool:
        """Wait up to ``timeout`` s until every publish so far is on the wire (QoS 0) or acknowledged."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                while self._pending and self._pending[0].is_published():
                    self._pending.popleft()
                if not self._pending and self._last_qos0 is not None and self._last_qos0.is_published():
                    self._last_qos0 = None
                head = self._pending[0] if self._pending else self._last_qos0
            if head is None:
                return True
            left = deadline - time.monotonic()
            if left <= 0 or not self._connected.is_set():
                return False
            try:
                head.wait_for_publish(min(left, 0.5))
            except (RuntimeError, ValueError):  # never queued: nothing to wait for
                with self._lock:
                    if self._pending and self._pending[0] is head:
                        self._pending.popleft()
                    elif self._last_qos0 is head:
                        self._last_qos0 = None

    # -- status ----------------------------------------------------------------------------

    def set_status(self, state: int, detail: str = "") -> None:
        """Publish this node's status (retained, ``ferhal/status/<node>``); re-sent after every reconnect."""
        if self.node is None:
            raise ConfigError("set_status needs a node name: connect(url, node='...')")
        try:
            state = State(state)
        except ValueError:
            raise ConfigError(f"status state {state!r} is invalid: 0 offline, 1 online, 2 fault") from None
        detail = detail or ""
        if not isinstance(detail, str) or len(detail.encode("utf-8")) > 256:
            raise ConfigError(f"status detail {detail!r} must be a string of at most 256 UTF-8 bytes")
        with self._lock:  # held while publishing, as the heartbeat: nothing lands after close()'s goodbye
            if self._closed:
                log.debug("status %s %r set after close: not published", State(state).name, detail)
                return
            self._status = (int(state), detail)
            self._was_online = self._was_online or state == State.ONLINE
            if self._connected.is_set():
                self._publish_status(int(state), detail)

    def _observe_status(self, _topic: str, message: Any) -> None:
        if isinstance(message, StatusMessage):
            self._clock.observe(message.seq)

    def _beat(self) -> None:
        """Re-publish the node's status every ``heartbeat`` s, so late readers on any broker see it."""
        assert self.heartbeat is not None
        while not self._stop_beat.wait(self.heartbeat):
            with self._lock:  # held while publishing: close() cannot slip its goodbye in between
                status = self._status
                if status is not None and self._connected.is_set() and not self._closed:
                    self._publish_status(*status)

    @property
    def status(self) -> tuple[int, str] | None:
        """The (state, detail) last set with set_status, or None."""
        return self._status

    def _status_message(self, state: int, detail: str) -> Any:
        assert self.node is not None
        seq = self._clock.next()
        return StatusMessage(
            state=State(state), detail=detail or None, source=self.node, seq=seq, stamp=now_us()
        )

    def _publish_status(self, state: int, detail: str) -> Any:
        assert self.node is not None
        msg = self._status_message(state, detail)
        # QoS 0 on purpose: paho re-sends unacknowledged QoS 1 messages *after* whatever on_connect
        # publishes, so a stale status would overwrite the fresh one after a reconnect. A lost QoS 0
        # status is repaired instead, because every (re)connect publishes the current one.
        info = self._client.publish(status_topic(self.node), _payload(msg), qos=0, retain=True)
        with self._lock:
            if info.rc == MQTTErrorCode.MQTT_ERR_SUCCESS:
                self._last_qos0 = info
        return info

    def _clear_status(self) -> None:
        """Delete the retained status (an empty retained payload, MQTT 3.1.1 §3.3.1.3)."""
        assert self.node is not None
        info = self._client.publish(status_topic(self.node), b"", qos=0, retain=True)
        with self._lock:
            if info.rc == MQTTErrorCode.MQTT_ERR_SUCCESS:
                self._last_qos0 = info

    # -- subscribing -----------------------------------------------------------------------

    def subscribe(
        self, pattern: str, handler: Handler | RetainHandler, *, qos: int = 0, raw: bool = False,
        timeout: float = 5.0, with_retain: bool = False,
    ) -> Subscription:
        """Call ``handler(topic, message)`` for every message on ``pattern`` (on the network thread).

        Payloads are decoded with ``ferhal.protocol.decode``; undecodable ones are logged and
        counted, never passed on. ``raw=True`` passes the payload bytes instead; ``with_retain=True``
        adds a third argument, the MQTT retain flag (True for a stored message sent on subscribing). Waits up to
        ``timeout`` seconds for the broker's SUBACK, so a message published after this returns
        is delivered.
        """
        if self._closed:
            raise BusError(f"bus to {self.url} is closed: cannot subscribe to {pattern!r}")
        check_pattern(pattern)
        if qos not in (0, 1, 2):
            raise ConfigError(f"qos {qos!r} is invalid: MQTT QoS is 0, 1 or 2")
        sub = Subscription(self, pattern, handler, qos, raw, with_retain)
        with self._lock:
            self._subs.append(sub)
            self._match_cache.clear()
            self._cache_bytes = 0
            wanted = self._patterns()[pattern]
        self._update_max_packet()
        if not self._connected.is_set():
            return sub  # subscribed by on_connect when the connection comes (back)
        rc, mid = self._client.subscribe(pattern, wanted)
        self._remember_filters(mid, [pattern])
        if rc != MQTTErrorCode.MQTT_ERR_SUCCESS or mid is None or self._on_network_thread():
            return sub  # not connected after all, or called from a handler: on_connect / no wait
        codes = self._wait_ack(mid, timeout)
        if codes is None:
            log.warning("no SUBACK for %r from %s within %g s; keeping the subscription", pattern, self.url,
                        timeout)
        elif any(getattr(c, "is_failure", False) for c in codes):
            with self._lock:
                self._subs.remove(sub)
                self._match_cache.clear()
                self._cache_bytes = 0
            self._update_max_packet()
            raise BusError(f"broker {self.url} refused the subscription to {pattern!r}")
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        """End one subscription; the filter is unsubscribed at the broker when no one else uses it."""
        with self._lock:
            if sub not in self._subs:
                return
            self._subs.remove(sub)
            self._match_cache.clear()
            self._cache_bytes = 0
            still_used = any(s.pattern == sub.pattern for s in self._subs)
        self._update_max_packet()
        if not still_used and not self._closed and self._connected.is_set():
            self._client.unsubscribe(sub.pattern)

    def messages(
        self, pattern: str, timeout: float | None = None, *, maxsize: int | None = None, raw: bool = False
    ) -> MessageStream:
        """Iterate (topic, message) on ``pattern``; iteration ends after ``timeout`` s idle or at close.

        The queue holds at most ``maxsize`` messages (default the bus's ``queue_size``); when the
        consumer falls behind, the oldest are dropped and counted.
        """
        stream = MessageStream(maxsize or self.queue_size, timeout)
        self._attach(stream, pattern, raw)
        return stream

    def latest(self, pattern: str, *, raw: bool = False) -> Latest:
        """Keep-latest subscription (for frames): ``get(timeout)`` returns the newest untaken message."""
        slot = Latest()
        self._attach(slot, pattern, raw)
        return slot

    def _attach(self, sink: MessageStream | Latest, pattern: str, raw: bool) -> None:
        def feed(topic: str, message: Any) -> None:
            before = sink.dropped
            sink.put((topic, message))
            if sink.dropped != before:
                with self._lock:
                    self._counts["dropped"] += sink.dropped - before

        sub = self.subscribe(pattern, feed, raw=raw)
        with self._lock:
            self._sinks.add(sink)

        def on_close() -> None:
            with self._lock:
                self._sinks.discard(sink)
            sub.cancel()

        sink._on_close = on_close

    def _patterns(self) -> dict[str, int]:
        """Every filter in use with the highest QoS asked for it (caller holds the lock)."""
        wanted: dict[str, int] = {}
        for s in self._subs:
            wanted[s.pattern] = max(wanted.get(s.pattern, 0), s.qos)
        return wanted

    def _remember_filters(self, mid: int | None, filters: list[str]) -> None:
        """Which filters a SUBSCRIBE carried, so its SUBACK can say what QoS each was granted."""
        if mid is None:
            return
        with self._lock:
            if mid in self._acks:  # the SUBACK came first (paho's thread was quicker than this one)
                self._grant(filters, self._acks[mid])
                return
            self._sub_filters[mid] = filters
            while len(self._sub_filters) > _ACK_MEMORY:
                self._sub_filters.popitem(last=False)

    def _grant(self, filters: list[str], codes: list[Any]) -> None:
        """Note the QoS a SUBACK granted each filter (caller holds the lock)."""
        for f, code in zip(filters, codes, strict=False):
            value = getattr(code, "value", code)
            if isinstance(value, int) and 0 <= value <= 2:
                self._granted[f] = value

    @_guarded
    def _on_subscribe(self, client: mqtt.Client, userdata: Any, mid: int, codes: Any, props: Any) -> None:
        with self._ack_cond:  # the bus lock: filters and acks change together
            self._grant(self._sub_filters.pop(mid, []), list(codes))
            self._acks[mid] = list(codes)
            while len(self._acks) > _ACK_MEMORY:
                self._acks.popitem(last=False)
            self._ack_cond.notify_all()

    def _wait_ack(self, mid: int, timeout: float) -> list[Any] | None:
        deadline = time.monotonic() + timeout
        with self._ack_cond:
            while mid not in self._acks:
                left = deadline - time.monotonic()
                if left <= 0 or self._closed:
                    return None
                self._ack_cond.wait(min(left, 1.0))
            return self._acks.pop(mid)

    # -- receiving -------------------------------------------------------------------------

    def _update_max_packet(self) -> None:
        """The socket-level limit: a frame's size, or 4 KiB when every filter is an expression or status
        topic (so ferhal-drive and ferhal-link never read more than that); the topic may add 64 KiB."""
        with self._lock:
            small = bool(self._subs) and all(s.pattern.startswith(SMALL_TOPICS) for s in self._subs)
        payload = SMALL_MESSAGE_BYTES if small else self.max_payload
        # a PUBLISH body: a topic of up to 2 + 65535 bytes, a packet id, the payload
        self._client.max_packet = payload + 2 + 65535 + 2

    def _on_refused(self, why: str, value: int, what: bytes) -> None:
        """Called by the paho reader for a packet over the size limit or a PUBLISH above our QoS."""
        with self._lock:
            self._counts["oversized" if why == "oversized" else "qos_dropped"] += 1
            self._refusals += 1
            n = self._refusals
        if n <= _LOG_FIRST or n % _LOG_EVERY == 0:
            if why == "oversized":
                log.warning("refused an incoming packet of %d bytes from %s (limit %d): read and dropped "
                            "[%d refused so far]", value, self.url, self._client.max_packet, n)
            else:
                log.warning("dropped a QoS %d PUBLISH on %r from %s: above the QoS subscribed with "
                            "[%d refused so far]", value, what[:80], self.url, n)

    def _allowed_qos(self, topic: bytes) -> int:
        """The highest QoS granted to a subscription matching ``topic`` (what it asked for, until the
        SUBACK says; 0 if the topic is not UTF-8)."""
        try:
            text = topic.decode("utf-8")
        except UnicodeDecodeError:
            return 0
        with self._lock:
            return max(
                (min(s.qos, self._granted.get(s.pattern, s.qos)) for s in self._subs if matches(s.pattern, text)),
                default=0,
            )

    def _subs_for(self, topic: str) -> list[Subscription]:
        """The subscriptions matching ``topic``, from a cache bounded in topics and bytes (caller holds the lock)."""
        subs = self._match_cache.get(topic)
        if subs is not None:
            return subs
        subs = [s for s in self._subs if matches(s.pattern, topic)]
        if len(topic) <= _CACHE_TOPIC_MAX:
            if len(self._match_cache) >= _CACHE_TOPICS or self._cache_bytes + len(topic) > _CACHE_BYTES:
                self._match_cache.clear()
                self._cache_bytes = 0
            self._match_cache[topic] = subs
            self._cache_bytes += len(topic)
        return subs

    @_guarded
    def _on_message(self, client: mqtt.Client, userdata: Any, msg: mqtt.MQTTMessage) -> None:
        try:
            topic = msg.topic
        except UnicodeDecodeError:
            self._undecodable(repr(msg._topic[:80]), len(msg.payload), "the topic is not valid UTF-8")
            return
        payload = msg.payload if type(msg.payload) is bytes else bytes(msg.payload)
        with self._lock:
            self._counts["received"] += 1
            subs = self._subs_for(topic)
        if not subs:
            return
        if not payload and topic.startswith(_STATUS_PREFIX):  # a node cleared its retained status
            subs = [s for s in subs if s.raw]
        limit = topic_limit(topic, self.max_pixels)
        if len(payload) > limit:
            with self._lock:
                self._counts["oversized"] += 1
                self._refusals += 1
                n = self._refusals
            if n <= _LOG_FIRST or n % _LOG_EVERY == 0:
                log.warning("dropped %d bytes on %r: over the topic's limit of %d bytes [%d refused so far]",
                            len(payload), topic, limit, n)
            self._tell_drop(topic, len(payload), f"oversize payload ({len(payload)} bytes > {limit})")
            return
        decoded: Any = None
        if any(not s.raw for s in subs):
            decoded = self._decode(topic, payload)
        for s in subs:
            if s.raw:
                self._call(s, topic, payload, msg.retain)
            elif decoded is not None:
                self._call(s, topic, decoded, msg.retain)

    def _decode(self, topic: str, payload: bytes) -> Any:
        try:
            msg = decode(payload)
        except ProtocolError as exc:
            reason = str(exc)
        except Exception as exc:  # a decoder bug must not kill the network thread either
            reason = f"decoder failed: {type(exc).__name__}: {exc}"
        else:
            if msg.kind is Kind.FRAME or len(payload) <= SMALL_MESSAGE_BYTES:
                return msg
            kind = msg.kind.name.lower()
            reason = f"{'an' if kind[0] in 'aeiou' else 'a'} {kind} message may be at most {SMALL_MESSAGE_BYTES} bytes"
        self._undecodable(repr(topic), len(payload), reason)
        return None

    def _undecodable(self, topic: str, size: int, reason: str) -> None:
        with self._lock:
            self._counts["undecodable"] += 1
            n = self._counts["undecodable"]
        if n <= _LOG_FIRST or n % _LOG_EVERY == 0:
            log.warning("undecodable payload (%d bytes) on %s: %s [%d so far]", size, topic, reason, n)
        self._tell_drop(topic, size, f"undecodable: {reason}")

    def _tell_drop(self, topic: str, size: int, reason: str) -> None:
        for fn in list(self.drop_listeners):
            try:
                fn(topic, size, reason)
            except Exception as exc:  # a listener's bug must not stop the network thread
                log.debug("drop listener failed: %s", exc)

    def _call(self, sub: Subscription, topic: str, message: Any, retain: bool = False) -> None:
        try:
            if sub.with_retain:
                sub.handler(topic, message, bool(retain))  # type: ignore[call-arg]
            else:
                sub.handler(topic, message)  # type: ignore[call-arg]
        except Exception:
            with self._lock:
                self._counts["handler_errors"] += 1
                n = self._counts["handler_errors"]
            if n <= _LOG_FIRST or n % _LOG_EVERY == 0:
                log.exception(
                    "handler %r for %r raised on %r [%d so far]", sub.handler, sub.pattern, topic, n
                )

    # -- lifetime --------------------------------------------------------------------------

    @property
    def stats(self) -> BusStats:
        """A snapshot of this bus's counters."""
        with self._lock:
            return BusStats(**self._counts)

    @property
    def closed(self) -> bool:
        """Whether close() was called."""
        return self._closed

    def close(self, timeout: float = 2.0, detail: str = STOPPED) -> None:
        """Say goodbye on the node's status topic, disconnect cleanly (no will), end every queue; idempotent.

        A node that was online leaves ``offline`` with ``detail`` (retained); a node that never was
        (its device never started) clears its retained status instead, so no stale "offline" stays.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._goodbye = detail
            sinks = list(self._sinks)
            was_online = self._was_online
        self._stop_beat.set()
        said = False
        if self.node is not None and self._connected.is_set():
            said = True
            if was_online:
                self._publish_status(0, detail)
            else:
                self._clear_status()
        # paho 2.2 can garble the last packets when disconnect() races the network thread's
        # writes, so everything published goes out (or times out) before the DISCONNECT.
        off_thread = not self._on_network_thread()
        if off_thread and not self.flush(timeout):
            log.warning("closing %s with publishes not yet acknowledged", self.url)
        self._client.disconnect()
        self._client.loop_stop()
        self._connected.clear()
        if self.node is not None and not said and off_thread and self._counts["connects"]:
            # The connection was down (paho between tries): whatever the broker holds for us, an "online"
            # restored after its restart say, would stay for ever; say the goodbye over a connection of its own.
            self._goodbye_aside(was_online, detail, timeout)
        for sink in sinks:
            sink.close()
        with self._ack_cond:
            self._ack_cond.notify_all()

    def _goodbye_aside(self, was_online: bool, detail: str, timeout: float) -> bool:
        """Publish the goodbye (or clear a never-online status) over a short connection of its own, once the
        bus's own client has stopped (so nothing it sends can come after); False if the broker is not there."""
        assert self.node is not None
        payload = _payload(self._status_message(0, detail)) if was_online else b""
        side = self._new_client(_client_id(self.node))
        side.on_socket_open = _no_delay
        side.connect_timeout = timeout
        answered = threading.Event()
        refused: list[str] = []

        def on_connect(_c: Any, _u: Any, _f: Any, reason: Any, _p: Any) -> None:
            if reason.is_failure:
                refused.append(str(reason))
            answered.set()

        side.on_connect = on_connect
        deadline = time.monotonic() + timeout
        try:
            side.connect(self.url.host, self.url.port, keepalive=max(5, int(timeout) + 1))
        except (OSError, ssl.SSLError, ValueError) as exc:
            log.warning("closed with the connection to %s down and could not say goodbye on %s: %s; the broker "
                        "keeps what it has there", self.url, status_topic(self.node), exc)
            return False
        side.loop_start()
        try:
            if not answered.wait(max(0.0, deadline - time.monotonic())) or refused:
                why = refused[0] if refused else f"no CONNACK within {timeout:g} s"
                log.warning("closed with the connection to %s down and could not say goodbye on %s: %s",
                            self.url, status_topic(self.node), why)
                return False
            info = side.publish(status_topic(self.node), payload, qos=1, retain=True)
            info.wait_for_publish(max(0.05, deadline - time.monotonic()))
            if not info.is_published():
                log.warning("goodbye on %s not acknowledged by %s within %g s", status_topic(self.node),
                            self.url, timeout)
                return False
            log.debug("said goodbye on %s over a connection of its own", status_topic(self.node))
            return True
        except (RuntimeError, ValueError) as exc:  # paho could not queue it (the connection dropped again)
            log.warning("could not say goodbye on %s: %s", status_topic(self.node), exc)
            return False
        finally:
            side.disconnect()
            side.loop_stop()

    def __enter__(self) -> Bus:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "connected" if self.connected else "reconnecting"
        return f"<Bus {self.url} node={self.node!r} {state}>"


#: TCP keep-alive and TCP_USER_TIMEOUT on the broker socket (DECISIONS: a dead connection is noticed in seconds):
#: probes after 5 s idle, every 2 s, 3 of them; data unacknowledged for 10 s ends the connection
KEEPALIVE_OPTIONS = (("TCP_KEEPIDLE", 5), ("TCP_KEEPINTVL", 2), ("TCP_KEEPCNT", 3), ("TCP_USER_TIMEOUT", 10_000))


def _no_delay(client: mqtt.Client, userdata: Any, sock: Any) -> None:
    """Tune a new broker socket: Nagle off (paho leaves it on, and a small publish then waits for the peer's
    delayed ACK whenever an earlier one is still unacknowledged); keep-alive probes and a user timeout, so a
    cable pulled on either side is noticed in about 10 s instead of paho's 1.5 x keep-alive or TCP's 15 min."""
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
    except (OSError, AttributeError):  # not a TCP socket (a proxy or test double): nothing to tune
        return
    for name, value in KEEPALIVE_OPTIONS:
        opt = getattr(socket, name, None)
        if opt is None:  # not Linux: keep what the platform has
            continue
        try:
            sock.setsockopt(socket.IPPROTO_TCP, opt, value)
        except OSError:
            pass


def connect(
    url: str = DEFAULT_URL,
    node: str | None = None,
    *,
    timeout: float = 5.0,
    keepalive: int = 30,
    client_id: str | None = None,
    ca_file: str | None = None,
    reconnect_min: float = 0.5,
    reconnect_max: float = 30.0,
    queue_size: int = 1000,
    max_queued: int = 10_000,
    heartbeat: float | None = DEFAULT_HEARTBEAT,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> Bus:
    """Connect to the broker at ``url`` and wait for its CONNACK (at most ``timeout`` seconds).

    ``node`` names this process on the bus: its status goes to ``ferhal/status/<node>`` (retained)
    and its MQTT will is its own offline status; the status is re-published every ``heartbeat``
    seconds (0 or None: only on changes and reconnects). Incoming payloads are bounded: frames by the
    pixel budget ``max_pixels`` (3 bytes a pixel plus 4 KiB), expressions and statuses by 4 KiB
    (docs/PROTOCOL.md §4). ConfigError for a bad URL or option, BusError when the broker cannot be
    reached or refuses.
    """
    if timeout <= 0:
        raise ConfigError(f"timeout {timeout!r} must be positive seconds")
    if not 0 < reconnect_min <= reconnect_max:
        raise ConfigError(
            f"reconnect delays {reconnect_min!r}..{reconnect_max!r} must satisfy 0 < min <= max"
        )
    if queue_size < 1:
        raise ConfigError(f"queue_size {queue_size!r} must be at least 1")
    if max_queued < 1:
        raise ConfigError(f"max_queued {max_queued!r} must be at least 1 (QoS 1/2 publishes held by the client)")
    if heartbeat is not None and not 0 <= heartbeat < float("inf"):
        raise ConfigError(f"heartbeat {heartbeat!r} must be a number of seconds >= 0 (0: no heartbeat)")
    if type(max_pixels) is not int or max_pixels < 1:
        raise ConfigError(f"max_pixels {max_pixels!r} must be a whole number of pixels >= 1")
    if not 1 <= keepalive <= 65535:
        raise ConfigError(f"keepalive {keepalive!r} must be 1..65535 seconds")
    bus = Bus(
        parse_url(url),
        node=node,
        keepalive=keepalive,
        client_id=client_id,
        ca_file=ca_file,
        reconnect_min=reconnect_min,
        reconnect_max=reconnect_max,
        queue_size=queue_size,
        max_queued=max_queued,
        heartbeat=heartbeat,
        max_pixels=max_pixels,
    )
    bus._start(timeout)
    return bus


def _payload(message: Any) -> bytes:
    """Bytes go as they are; anything else must be a protocol message and is encoded."""
    if isinstance(message, bytes | bytearray | memoryview):
        return bytes(message)
    return bytes(encode(message))


def _client_id(node: str | None) -> str:
    """An MQTT 3.1.1 client id every server must accept: at most 23 of [0-9a-zA-Z], unique per process."""
    stem = re.sub(r"[^0-9a-zA-Z]", "", node or "ferhal")[:12] or "ferhal"
    return f"{stem}{secrets.token_hex(5)}"
