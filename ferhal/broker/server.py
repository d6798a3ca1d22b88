"""The MQTT 3.1.1 broker on asyncio: one Connection protocol per client, one Broker holding the state."""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import os
import socket
import ssl
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import cast

from ferhal.broker import codec
from ferhal.broker.auth import Acl, Authenticator, load_password_file
from ferhal.broker.codec import ConnackCode, MalformedPacket, parse_fixed_header
from ferhal.broker.config import BrokerConfig
from ferhal.broker.persist import Store
from ferhal.broker.sessions import Delivery, Inflight, Message, RetainedStore, Session, SubscriptionIndex
from ferhal.broker.topics import filter_error

log = logging.getLogger("ferhal.broker")

VERSION = "ferhal-broker 0.1.0"
_PUBACK = 0x40
_PUBREC = 0x50
_PUBREL = 0x62
_PUBCOMP = 0x70
_PINGRESP = b"\xd0\x00"
# The largest CONNECT: 5-byte fixed header, 10-byte variable header and five length-prefixed fields of at
# most 65535 bytes (client id, will topic, will message, user name, password): the bound before CONNECT.
CONNECT_MAX = 5 + 10 + 5 * (2 + 65535)
ROUTE_SLICE = 2000  # packets + deliveries per turn of one connection's input before others are served
_ACK_TYPES = frozenset((_PUBACK, _PUBREC, _PUBREL, _PUBCOMP))
_ACK_FIRST = {codec.Puback: _PUBACK, codec.Pubrec: _PUBREC, codec.Pubrel: _PUBREL, codec.Pubcomp: _PUBCOMP}


def encode_ack_type(p: codec.Puback | codec.Pubrec | codec.Pubrel | codec.Pubcomp) -> int:
    """The fixed-header first byte of an acknowledgement packet."""
    return _ACK_FIRST[type(p)]


@dataclass
class Stats:
    """Counters published under $SYS/broker/... and kept for tests."""

    connects_total: int = 0
    messages_received: int = 0
    messages_sent: int = 0
    bytes_received: int = 0
    bytes_sent: int = 0
    messages_dropped: int = 0
    publish_denied: int = 0
    subscribe_denied: int = 0
    packets_malformed: int = 0
    connections_refused: int = 0
    auth_failures: int = 0


def is_loopback(host: str) -> bool:
    """True when ``host`` names only this machine (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _raise_fd_limit(want: int) -> None:
    """Lift the soft open-files limit towards ``want`` (within the hard limit): at the usual 1024, accept()
    would fail with EMFILE before max_connections + max_pending sockets are open."""
    try:
        import resource

        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        target = want if hard == resource.RLIM_INFINITY else min(want, hard)
        if soft != resource.RLIM_INFINITY and soft < target:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
    except (ImportError, ValueError, OSError) as exc:
        log.warning("cannot raise the open-files limit to %d: %s", want, exc)


def _ack(first: int, pid: int) -> bytes:
    return struct.pack("!BBH", first, 2, pid)


class Connection(asyncio.Protocol):
    """One client connection: parses its bytes, applies the spec, writes coalesced output."""

    def __init__(self, broker: Broker) -> None:
        self.broker = broker
        self.loop = broker.loop
        self.transport: asyncio.Transport | None = None
        self.peer = "?"
        self.buf = bytearray()
        self.session: Session | None = None
        self.client_id: str | None = None
        self.username: str | None = None
        self.will: Message | None = None
        self.will_serial = 0  # the will's row in the persistence store (0: not stored)
        self.keep_alive = 0.0
        self.last_rx = 0.0
        self.connected = False  # CONNECT accepted
        self.closing = False
        self.busy = False  # CONNECT being authenticated: do not parse further packets yet
        self.writable = True
        self._out: list[bytes] = []
        self._work = 0  # packets + deliveries handled in this slice of the input buffer
        self._slice_pending = False
        self._held: list[bytes] = []  # sync persistence: acks waiting for the store's commit
        self._flush_scheduled = False
        self._timer: asyncio.TimerHandle | None = None
        self._stall: asyncio.TimerHandle | None = None
        self._resumed_at = 0.0
        self.protocol_level = codec.PROTOCOL_LEVEL

    # -- asyncio.Protocol ------------------------------------------------------------------------

    def connection_made(self, base: asyncio.BaseTransport) -> None:
        transport = cast(asyncio.Transport, base)  # uvloop's transports are not asyncio.Transport subclasses
        self.transport = transport
        peer = transport.get_extra_info("peername")
        self.peer = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else str(peer)
        transport.set_write_buffer_limits(high=256 * 1024, low=64 * 1024)
        sock = transport.get_extra_info("socket")
        if sock is not None and sock.family in (socket.AF_INET, socket.AF_INET6):
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # acks must not wait for Nagle
            except OSError:
                pass
        b = self.broker
        b.connections.add(self)
        # Connections that have not sent CONNECT are bounded on their own: the oldest goes first, so idle
        # sockets can never use up the slots of clients that authenticate (max_connections).
        b.pending[self] = None
        if len(b.pending) > b.config.max_pending:
            oldest = next(iter(b.pending))
            b.pending.pop(oldest)
            b.stats.connections_refused += 1
            log.info("%s: %d connections without CONNECT, closing the oldest", oldest.peer, b.config.max_pending)
            oldest.closing = True
            if oldest.transport is not None:
                oldest.transport.abort()
        self.last_rx = self.loop.time()
        self._timer = self.loop.call_later(b.config.connect_timeout, self._connect_timeout)

    def data_received(self, data: bytes) -> None:
        self.broker.stats.bytes_received += len(data)
        self.last_rx = self.loop.time()
        self.buf += data
        if not self.busy:
            self._process()

    def eof_received(self) -> bool | None:
        return False  # close our side too

    def pause_writing(self) -> None:
        # Backpressure: a client that does not read gets nothing more read from it either, so its
        # acknowledgements (PUBACK, PUBREC, ...) cannot pile up in our write buffer. The stall timer
        # bounds how long: a client that cannot take its messages is gone (will published).
        self.writable = False
        if self.transport is not None and not self.busy:
            self.transport.pause_reading()
        if self._stall is None and not self.closing:
            self._stall = self.loop.call_later(self._stall_timeout(), self._write_stalled)

    def resume_writing(self) -> None:
        self.writable = True
        self._resumed_at = self.loop.time()
        if self._stall is not None:
            self._stall.cancel()
            self._stall = None
        if self.transport is not None and not self.busy and not self.closing:
            self.transport.resume_reading()
        self.pump()

    def _stall_timeout(self) -> float:
        t = self.broker.config.write_stall_timeout
        if t is not None:
            return t
        return self.keep_alive if self.keep_alive else 30.0  # keep_alive is already 1.5 x the client's

    def _write_stalled(self) -> None:
        self._stall = None
        if self.closing or self.writable:
            return
        log.info("%s (%s): write stall: nothing drained for %.1f s, closing", self.client_id or "-", self.peer,
                 self._stall_timeout())
        self.close("write stall")  # will published
        if self.transport is not None:
            self.transport.abort()

    def connection_lost(self, exc: Exception | None) -> None:
        b = self.broker
        b.connections.discard(self)
        b.pending.pop(self, None)
        if self.connected:
            b.n_connected -= 1
        for t in (self._timer, self._stall):
            if t is not None:
                t.cancel()
        self._timer = self._stall = None
        self.closing = True
        if self.will is not None:
            will, self.will = self.will, None
            log.debug("%s: publishing will on %s", self.client_id, will.topic)
            b.publish_will(will, self.username, self.client_id or "")
        if self.will_serial and b.store is not None:
            b.store.del_will(self.will_serial)
            b._urgent()
        self.will_serial = 0
        s = self.session
        self.session = None
        if s is not None and s.connection is self:
            s.connection = None
            if s.clean:
                b.discard_session(s)
        if self.connected:
            log.debug("%s (%s) disconnected%s", self.client_id, self.peer, f": {exc}" if exc else "")

    # -- output ----------------------------------------------------------------------------------

    def send(self, data: bytes) -> None:
        """Queue bytes for the socket; written together when the input batch in hand is done (or, outside
        one, at the end of this loop iteration)."""
        self._out.append(data)
        if not self._flush_scheduled:
            self._flush_scheduled = True
            b = self.broker
            b.dirty.append(self)
            if not b.flush_pending:
                b.flush_pending = True
                self.loop.call_soon(b.flush_dirty)

    def _flush(self) -> None:
        self._flush_scheduled = False
        out = self._out
        if not out or self.transport is None or self.transport.is_closing():
            out.clear()
            return
        data = out[0] if len(out) == 1 else b"".join(out)
        out.clear()
        self.broker.stats.bytes_sent += len(data)
        self.transport.write(data)

    def close(self, reason: str, *, will: bool = True) -> None:
        """Flush what is queued and close; the will is published unless ``will`` is False."""
        if self.closing:
            return
        self.closing = True
        if not will:
            self.will = None
        log.debug("%s (%s): closing: %s", self.client_id or "-", self.peer, reason)
        self._flush()
        if self.transport is not None:
            self.transport.close()
            # close() waits for the write buffer to drain; a peer that never reads must not hold us.
            self.loop.call_later(5.0, self._abort)

    def _abort(self) -> None:
        if self.transport is not None and self in self.broker.connections:
            self.transport.abort()

    # -- delivery --------------------------------------------------------------------------------

    def deliver(self, d: Delivery) -> None:
        """Send now when nothing waits before it, else queue (bounded; oldest QoS 0 dropped first)."""
        s = self.session
        if s is None:
            return
        if s.stored and d.qos and not d.rid:
            self.broker.track(s, d)
        if self.writable and not s.queue and (d.qos == 0 or len(s.inflight) < s.max_inflight):
            self._send_delivery(s, d)
        else:
            self.broker.enqueue(s, d)

    def _send_delivery(self, s: Session, d: Delivery) -> None:
        pid = None
        if d.qos:
            pid = s.next_packet_id()
            s.inflight[pid] = Inflight(d, "publish")
            d.pid, d.state = pid, "publish"
            if d.rid:
                self.broker.store.set_msg(d)  # type: ignore[union-attr]
        self.broker.stats.messages_sent += 1
        self.send(s.publish_packet(d, pid))

    def pump(self) -> None:
        """Move queued deliveries to the socket while it accepts them and the in-flight window allows."""
        s = self.session
        if s is None or self.closing or not self.connected:
            return
        q = s.queue
        while q and self.writable:
            if q[0].qos and len(s.inflight) >= s.max_inflight:
                break
            self._send_delivery(s, s.popleft())
            if len(self._out) >= 256:
                self._flush()

    # -- input -----------------------------------------------------------------------------------

    def _process(self) -> None:
        buf = self.buf
        pos = 0
        limit = self.broker.config.max_packet_size
        if not self.connected:
            limit = min(limit, CONNECT_MAX)
        self._work = 0
        sliced = False
        try:
            while not self.closing and not self.busy:
                if self._work >= ROUTE_SLICE:
                    sliced = True  # the rest after other clients had their turn (see _next_slice)
                    break
                if not self.connected and pos < len(buf) and buf[pos] != 0x10:
                    # Refuse at the first byte: no need to wait for the body of what cannot be CONNECT.
                    raise MalformedPacket(f"first packet: header byte {buf[pos]:#04x}, must be CONNECT (0x10)")
                hdr = parse_fixed_header(buf, pos)
                if hdr is None:
                    break
                first, length, hlen = hdr
                if hlen + length > limit:
                    raise MalformedPacket(f"packet size: {hlen + length} bytes is over the limit {limit}")
                end = pos + hlen + length
                if end > len(buf):
                    break
                if length == 2 and first in _ACK_TYPES and self.connected:
                    # Fast path for the acknowledgements that dominate QoS 1/2 traffic.
                    pid = (buf[pos + hlen] << 8) | buf[pos + hlen + 1]
                    pos = end
                    if not pid:
                        raise MalformedPacket("ack packet identifier: 0 is not allowed (spec 2.3.1)")
                    self._on_ack(first, pid)
                    self._work += 1
                    continue
                self._work += 1
                if first & 0xF0 == 0x30 and self.connected:
                    self._on_publish(first, buf, pos + hlen, end)  # parsed in place: the hot path
                    pos = end
                    continue
                body = bytes(buf[pos + hlen : end])
                pos = end
                self._dispatch(codec.decode_body(first, body))
        except MalformedPacket as exc:
            self.broker.stats.packets_malformed += 1
            log.warning("%s (%s): protocol violation, closing: %s", self.client_id or "-", self.peer, exc)
            self.close(str(exc))
        finally:
            del buf[:pos]
        if self._held or (self.broker.sync and self.broker.store.urgent):  # type: ignore[union-attr]
            self._commit_then_ack()
        if self.connected and not self.closing:
            self.pump()
        self.broker.flush_dirty()  # what this batch produced goes out now, not one loop pass later
        if sliced and not self.closing and not self._slice_pending:
            self._slice_pending = True
            if self.transport is not None:
                self.transport.pause_reading()  # the buffer holds enough work: read no more meanwhile
            self.loop.call_soon(self._next_slice)

    def _next_slice(self) -> None:
        """Go on with a buffer left unfinished, once the loop has served other connections' I/O."""
        self._slice_pending = False
        if self.closing or self.transport is None:
            return
        if self.writable and not self.busy:
            self.transport.resume_reading()
        if not self.busy:
            self._process()

    def _commit_then_ack(self) -> None:
        """Sync mode: make what this batch changed durable, then send its acknowledgements; when the
        store cannot take it, the publisher is closed unacknowledged (it re-sends after reconnecting)."""
        held, self._held = self._held, []
        store = self.broker.store
        if store is None or store.commit():
            for a in held:
                self.send(a)
        elif held and not self.closing:
            self.close("persistence store full: not acknowledged", will=False)
            if self.transport is not None:
                self.transport.abort()

    def _dispatch(self, p: codec.Packet) -> None:
        if not self.connected:
            if not isinstance(p, codec.Connect):
                raise MalformedPacket(f"first packet: {type(p).__name__.upper()}, must be CONNECT (spec MQTT-3.1.0-1)")
            self._on_connect(p)
            return
        s = self.session
        assert s is not None
        if isinstance(p, codec.Puback | codec.Pubrec | codec.Pubcomp | codec.Pubrel):
            self._on_ack(encode_ack_type(p), p.packet_id)
        elif isinstance(p, codec.Subscribe):
            self._on_subscribe(s, p)
        elif isinstance(p, codec.Unsubscribe):
            for f in p.topics:
                if s.subscriptions.pop(f, None) is not None:
                    self.broker.subs.remove(f, s.client_id)
                    if s.stored:
                        self.broker.store.del_sub(s.client_id, f)  # type: ignore[union-attr]
            self.send(_ack(0xB0, p.packet_id))
        elif isinstance(p, codec.Pingreq):
            self.send(_PINGRESP)
        elif isinstance(p, codec.Disconnect):
            self.close("DISCONNECT", will=False)
        elif isinstance(p, codec.Connect):
            raise MalformedPacket("CONNECT: a second CONNECT on one connection (spec MQTT-3.1.0-2)")
        else:
            raise MalformedPacket(f"{type(p).__name__.upper()}: a client must not send it")

    def _on_ack(self, first: int, pid: int) -> None:
        """PUBACK, PUBREC, PUBCOMP (for our deliveries) and PUBREL (for the client's QoS 2 publish)."""
        s = self.session
        assert s is not None
        store = self.broker.store
        if first == _PUBACK:
            e = s.inflight.get(pid)
            if e is not None and e.delivery.qos == 1:
                del s.inflight[pid]
                if e.delivery.rid:
                    store.del_msg(e.delivery.rid)  # type: ignore[union-attr]
        elif first == _PUBREC:
            e = s.inflight.get(pid)
            if e is not None and e.delivery.qos == 2:
                e.state = e.delivery.state = "pubrel"
                if e.delivery.rid:
                    store.set_msg(e.delivery)  # type: ignore[union-attr]
            self.send(_ack(_PUBREL, pid))
        elif first == _PUBCOMP:
            e = s.inflight.get(pid)
            if e is not None and e.delivery.qos == 2:
                del s.inflight[pid]
                if e.delivery.rid:
                    store.del_msg(e.delivery.rid)  # type: ignore[union-attr]
        else:
            if pid in s.incoming_qos2:
                s.incoming_qos2.discard(pid)
                if s.stored:
                    store.del_incoming(s.client_id, pid)  # type: ignore[union-attr]
            self.send(_ack(_PUBCOMP, pid))

    def _on_publish(self, first: int, buf: bytearray, start: int, end: int) -> None:
        """A PUBLISH body in ``buf[start:end]``: the checks of codec's decoder (spec 3.3), without building
        a Publish; the topic's length-prefixed wire bytes are kept for re-encoding it to subscribers."""
        qos = (first >> 1) & 3
        if qos == 3:
            raise MalformedPacket("PUBLISH QoS: 3 is not a valid QoS (spec MQTT-3.3.1-4)")
        if end - start < 2:
            raise MalformedPacket(f"PUBLISH topic name length: needs 2 bytes, {end - start} left (truncated packet)")
        tend = start + 2 + ((buf[start] << 8) | buf[start + 1])
        body = tend + 2 if qos else tend
        if body > end:
            raise MalformedPacket(f"PUBLISH topic name: needs {body - start - 2} bytes, {end - start - 2} left "
                                  "(truncated packet)")
        topic_bytes = bytes(buf[start:tend])
        topic = codec.check_utf8(topic_bytes[2:], "PUBLISH topic name")
        if not topic:
            raise MalformedPacket("PUBLISH topic name: empty (spec MQTT-4.7.3-1)")
        if "+" in topic or "#" in topic:
            raise MalformedPacket(f"PUBLISH topic name: {topic[:64]!r} contains a wildcard (spec MQTT-3.3.2-2)")
        pid = 0
        if qos:
            pid = (buf[tend] << 8) | buf[tend + 1]
            if not pid:
                raise MalformedPacket("PUBLISH packet identifier: 0 is not allowed (spec 2.3.1)")
        b = self.broker
        b.stats.messages_received += 1
        s = self.session
        assert s is not None
        m = Message(topic, bytes(buf[body:end]), qos, bool(first & 1), topic_bytes)
        # In sync mode acknowledgements wait in _held until the store has committed (end of _process).
        ack = self._held.append if b.sync else self.send
        if qos == 2:
            if pid in s.incoming_qos2:
                ack(_ack(_PUBREC, pid))
                return  # a duplicate: already routed once (delivery method B, spec 4.3.3)
            s.incoming_qos2.add(pid)
            if s.stored:
                b.store.add_incoming(s.client_id, pid)  # type: ignore[union-attr]
            self._route(s, m)
            ack(_ack(_PUBREC, pid))
            return
        self._route(s, m)
        if qos == 1:
            ack(_ack(_PUBACK, pid))

    def _route(self, s: Session, m: Message) -> None:
        b = self.broker
        if not b.may_publish(self.username, s.client_id, m.topic):
            b.stats.publish_denied += 1
            log.debug("%s: publish to %s denied", s.client_id, m.topic)
            return
        self._work += b.publish(m)

    # -- CONNECT ---------------------------------------------------------------------------------

    def _on_connect(self, c: codec.Connect) -> None:
        b = self.broker
        if codec.PROTOCOLS.get(c.protocol_name) != c.protocol_level:
            self._refuse(ConnackCode.BAD_PROTOCOL_VERSION,
                         f"{c.protocol_name} level {c.protocol_level}: only MQTT 4 (3.1.1) and MQIsdp 3 (3.1) spoken")
            return
        self.protocol_level = c.protocol_level
        if b.n_connected >= b.config.max_connections:
            b.stats.connections_refused += 1
            self._refuse(ConnackCode.SERVER_UNAVAILABLE, f"connection limit {b.config.max_connections} reached")
            return
        if not c.client_id:
            if not c.clean_session or c.protocol_level == 3:  # MQTT 3.1: an id of 1-23 characters, always
                self._refuse(ConnackCode.IDENTIFIER_REJECTED, "empty client id with clean session 0")
                return
            c.client_id = "ferhal-" + os.urandom(8).hex()
        if b.authenticator is not None:
            auth = b.authenticator
            if auth.needs_hash(c.username, c.password):
                # It sent a whole CONNECT: no longer one of the idle pending sockets a new one may evict.
                # Password checks in flight are bounded on their own (each is a scrypt off the loop).
                if b.authenticating >= b.config.max_pending:
                    b.stats.connections_refused += 1
                    self._refuse(ConnackCode.SERVER_UNAVAILABLE,
                                 f"{b.config.max_pending} password checks already running")
                    return
                b.pending.pop(self, None)
                b.authenticating += 1
                log.debug("%s: CONNECT as %r: checking the password", self.peer, c.username)
                self.busy = True
                if self.transport is not None:
                    self.transport.pause_reading()
                fut = self.loop.run_in_executor(None, auth.check, c.username, c.password)
                fut.add_done_callback(lambda f: self._auth_done(c, f))
                return
            code = auth.check(c.username, c.password)
            if code:
                self._auth_refused(c, code)
                return
        self._accept(c)

    def _auth_done(self, c: codec.Connect, fut: asyncio.Future[int]) -> None:
        self.broker.authenticating -= 1
        self.busy = False
        if self.closing or self.transport is None or self.transport.is_closing():
            return
        if self.writable:
            self.transport.resume_reading()
        try:
            code = fut.result()
        except Exception as exc:  # scrypt failure on a bad stored entry: refuse, never crash
            log.error("authentication of %r failed: %s", c.username, exc)
            code = ConnackCode.NOT_AUTHORIZED
        if code:
            self._auth_refused(c, code)
            return
        self._accept(c)
        self._process()

    def _auth_refused(self, c: codec.Connect, code: int) -> None:
        self.broker.stats.auth_failures += 1
        self._refuse(code, f"user {c.username!r}: {ConnackCode(code).name.lower()}")

    def _refuse(self, code: int, reason: str) -> None:
        log.info("%s: CONNACK %#04x: %s", self.peer, code, reason)
        self.send(codec.encode(codec.Connack(return_code=code, session_present=False)))
        self.close(reason, will=False)

    def _accept(self, c: codec.Connect) -> None:
        b = self.broker
        cid = c.client_id
        old = b.sessions.get(cid)
        if old is None and not b.make_room():
            b.stats.connections_refused += 1
            self._refuse(
                ConnackCode.SERVER_UNAVAILABLE, f"session limit {b.config.max_sessions} reached, none offline"
            )
            return
        if old is not None and old.connection is not None:
            prev: Connection = old.connection
            log.debug("%s: taken over by a new connection from %s", cid, self.peer)
            old.connection = None
            prev.session = None
            prev.close("session taken over")  # its will is published (abnormal end)
        session_present = False
        if c.clean_session or old is None or old.clean:
            if old is not None:
                b.discard_session(old)
            session = Session(cid, c.clean_session, b.config.max_queued_messages, b.config.max_inflight)
            b.sessions[cid] = session
            if b.store is not None and not c.clean_session:
                session.stored = True
                b.store.put_session(cid)
        else:
            session = old
            session_present = True
            b.sessions[cid] = b.sessions.pop(cid)  # most recently used last: eviction takes the front
        session.connection = self
        self.session = session
        self.client_id = cid
        self.username = c.username
        if c.will_topic is not None:
            self.will = Message(c.will_topic, c.will_payload, c.will_qos, c.will_retain)
            if b.store is not None:  # a crash of this run must not swallow it (published at the next start)
                self.will_serial = b.store.put_will(cid, c.username, c.will_topic, c.will_payload, c.will_qos,
                                                    c.will_retain)
                b._urgent()
        self.connected = True
        b.pending.pop(self, None)
        b.n_connected += 1
        b.stats.connects_total += 1
        if self._timer:
            self._timer.cancel()
            self._timer = None
        if c.keep_alive:
            self.keep_alive = c.keep_alive * 1.5
            self._timer = self.loop.call_later(self.keep_alive, self._keepalive_check)
        # MQTT 3.1 has no session-present bit: its CONNACK's first byte is reserved
        present_flag = session_present and self.protocol_level == codec.PROTOCOL_LEVEL
        self.send(codec.encode(codec.Connack(return_code=0, session_present=present_flag)))
        log.debug(
            "%s connected from %s (clean=%s, keepalive=%s, present=%s)",
            cid,
            self.peer,
            c.clean_session,
            c.keep_alive,
            session_present,
        )
        if session_present:
            # Re-send unacknowledged PUBLISH (DUP=1) and PUBREL with their original ids (spec 4.4).
            for pid, e in session.inflight.items():
                if e.state == "publish":
                    b.stats.messages_sent += 1
                    self.send(session.publish_packet(e.delivery, pid, dup=True))
                else:
                    self.send(_ack(_PUBREL, pid))
        self.pump()

    # -- timers ----------------------------------------------------------------------------------

    def _connect_timeout(self) -> None:
        self._timer = None
        if not self.connected and not self.closing:
            log.debug("%s: no CONNECT within %.1f s, closing", self.peer, self.broker.config.connect_timeout)
            self.close("connect timeout")

    def _keepalive_check(self) -> None:
        self._timer = None
        if self.closing:
            return
        now = self.loop.time()
        if not self.writable or now - self._resumed_at < 0.5:
            # Reading is (or was just) paused by our own backpressure, so what the client sent may still
            # wait in the kernel: the write-stall timer bounds this case; look again shortly.
            self._timer = self.loop.call_later(0.5, self._keepalive_check)
            return
        idle = now - self.last_rx
        if idle >= self.keep_alive:
            log.info("%s: keep-alive expired (%.1f s idle), closing", self.client_id, idle)
            self.close("keep-alive expired")  # will published
            if self.transport is not None:
                self.transport.abort()
            return
        self._timer = self.loop.call_later(self.keep_alive - idle, self._keepalive_check)

    # -- subscriptions ---------------------------------------------------------------------------

    def _on_subscribe(self, s: Session, p: codec.Subscribe) -> None:
        b = self.broker
        codes: list[int] = []
        granted: list[tuple[str, int]] = []
        for f, q in p.topics:
            err = filter_error(f)
            if err is not None:
                log.info("%s: subscribe %r refused: %s", s.client_id, f, err)
                codes.append(codec.SUBACK_FAILURE)
                continue
            if f not in s.subscriptions and len(s.subscriptions) >= b.config.max_subscriptions:
                b.stats.subscribe_denied += 1
                log.info("%s: subscribe %r refused: %d filters is the limit", s.client_id, f,
                         b.config.max_subscriptions)
                codes.append(codec.SUBACK_FAILURE)
                continue
            if not b.may_subscribe(self.username, s.client_id, f):
                b.stats.subscribe_denied += 1
                log.info("%s: subscribe %r denied by ACL", s.client_id, f)
                codes.append(codec.SUBACK_FAILURE)
                continue
            s.subscriptions[f] = q
            b.subs.add(f, s.client_id, q)
            if s.stored:
                b.store.put_sub(s.client_id, f, q)  # type: ignore[union-attr]
            codes.append(q)
            granted.append((f, q))
        self.send(codec.encode(codec.Suback(p.packet_id, codes)))
        for f, q in granted:
            for m in b.retained.matching(f):
                self.deliver(Delivery(m, min(m.qos, q), retain=True))


class Broker:
    """The broker's state (sessions, subscriptions, retained messages, stats) and its listeners."""

    def __init__(self, config: BrokerConfig | None = None) -> None:
        self.config = (config or BrokerConfig()).validate()
        self.loop: asyncio.AbstractEventLoop = None  # type: ignore[assignment]  # set in start()
        self.sessions: dict[str, Session] = {}
        self.subs = SubscriptionIndex()
        self.retained = RetainedStore(self.config.max_retained)
        self.connections: set[Connection] = set()
        self.pending: dict[Connection, None] = {}  # not yet CONNECTed, oldest first
        self.n_connected = 0
        self.authenticating = 0  # CONNECTs whose password check runs (bounded by max_pending too)
        self.dirty: list[Connection] = []  # connections with output queued in this batch
        self.flush_pending = False  # a flush_dirty is scheduled with call_soon
        self.stats = Stats()
        self.authenticator: Authenticator | None = None
        if self.config.users_file is not None or not self.config.anonymous_allowed:
            users = load_password_file(self.config.users_file) if self.config.users_file else {}
            self.authenticator = Authenticator(users, self.config.anonymous_allowed)
        self.acl = Acl.from_config(self.config)
        self.store: Store | None = None
        self.sync = False
        self._commit_task: asyncio.Task[None] | None = None
        self._commit_soon = False
        if self.config.persistence != "off":
            assert self.config.persistence_path is not None
            self.store = Store(self.config.persistence_path, self.config.persistence,
                               self.config.persistence_max_bytes)
            self.sync = self.config.persistence == "sync"
            self._load()
        self.servers: list[asyncio.Server] = []
        self.addresses: dict[str, tuple[str, int]] = {}
        self.started = time.monotonic()
        self._sys_task: asyncio.Task[None] | None = None
        self._sys_last: dict[str, str] = {}

    # -- lifecycle -------------------------------------------------------------------------------

    async def start(self) -> None:
        """Open the listeners (plain, TLS) and start the $SYS publisher."""
        self.loop = asyncio.get_running_loop()
        cfg = self.config
        _raise_fd_limit(cfg.max_connections + cfg.max_pending + 256)
        factory: Callable[[], Connection] = lambda: Connection(self)  # noqa: E731
        if cfg.plain:
            srv = await self.loop.create_server(factory, cfg.host, cfg.port, reuse_address=True, backlog=512)
            self.servers.append(srv)
            self.addresses["mqtt"] = srv.sockets[0].getsockname()[:2]
        if cfg.tls_enabled:
            ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            ctx.load_cert_chain(str(cfg.tls_certfile), str(cfg.tls_keyfile))
            srv = await self.loop.create_server(
                factory,
                cfg.host,
                cfg.tls_port,
                ssl=ctx,
                reuse_address=True,
                backlog=512,
                ssl_handshake_timeout=cfg.connect_timeout,
            )
            self.servers.append(srv)
            self.addresses["mqtts"] = srv.sockets[0].getsockname()[:2]
        for kind, (host, port) in self.addresses.items():
            log.info("listening on %s://%s:%d", kind, host, port)
        if not is_loopback(cfg.host) and cfg.anonymous_allowed:
            log.warning(
                "listening on %s with anonymous access allowed: anyone on the network can drive "
                "the robots; set [auth] users_file (ferhal-broker passwd FILE USER) and [tls] (README, broker)",
                cfg.host,
            )
        if cfg.sys_interval > 0:
            self._sys_task = self.loop.create_task(self._sys_loop())
        if self.store is not None:
            self._publish_stored_wills()
            self._commit_task = self.loop.create_task(self._commit_loop())

    async def stop(self) -> None:
        """Close listeners and every connection."""
        for task in (self._sys_task, self._commit_task):
            if task:
                task.cancel()
        for srv in self.servers:
            srv.close()
        for conn in list(self.connections):
            conn.will = None  # a broker shutdown is not the client's abnormal end
            conn.will_serial = 0
            if conn.transport is not None:
                conn.transport.abort()
        for srv in self.servers:
            await srv.wait_closed()
        if self.store is not None:
            self.store.del_wills()
            self.store.close()
            self.store = None

    # -- persistence -----------------------------------------------------------------------------

    def _load(self) -> None:
        """Rebuild retained messages and persistent sessions from the store."""
        assert self.store is not None
        retained, stored = self.store.load()
        for topic, payload, qos in retained:
            self.retained.put(Message(topic, payload, qos, True))
        queued = 0
        for st in stored:
            s = Session(st.client_id, False, self.config.max_queued_messages, self.config.max_inflight, stored=True)
            s.subscriptions = dict(st.subscriptions)
            for f, q in st.subscriptions.items():
                self.subs.add(f, st.client_id, q)
            s.incoming_qos2 = set(st.incoming_qos2)
            for sm in st.messages:
                d = Delivery(Message(sm.topic, sm.payload, sm.qos, sm.retain), sm.qos, sm.retain, sm.id)
                if sm.state == "queued" or sm.pid is None or sm.pid in s.inflight:
                    s.queue.append(d)
                else:
                    d.pid, d.state = sm.pid, sm.state
                    s.inflight[sm.pid] = Inflight(d, sm.state)
                queued += 1
            self.sessions[st.client_id] = s
        log.info("persistence (%s) %s: %d retained message(s), %d session(s), %d QoS 1/2 message(s)",
                 self.config.persistence, self.store.path, len(retained), len(stored), queued)

    def _publish_stored_wills(self) -> None:
        """Publish the wills of the connections the last run's crash cut (MQTT 3.1.1 §3.1.2.5: closed without
        DISCONNECT), once, so a client that died meanwhile does not stay "online" from a restored retained message."""
        assert self.store is not None
        wills = self.store.take_wills()
        for client_id, username, topic, payload, qos, retain in wills:
            self.publish_will(Message(topic, payload, qos, retain), username, client_id)
        if wills:
            log.info("published %d will(s) of connections the last run did not close (it ended without a "
                     "clean stop)", len(wills))
            self.store.commit()  # once: a crash right after this start must not publish them again

    def track(self, s: Session, d: Delivery) -> None:
        """Record a QoS 1/2 delivery owed to a stored session."""
        d.rid = self.store.new_msg(s.client_id, d)  # type: ignore[union-attr]
        if self.sync:
            self._urgent()

    def enqueue(self, s: Session, d: Delivery) -> None:
        """Queue a delivery (bounded); a stored one that was not kept is forgotten by the store too."""
        self.stats.messages_dropped += s.enqueue(d)
        if d.rid and (not s.queue or s.queue[-1] is not d):
            self.store.del_msg(d.rid)  # type: ignore[union-attr]
            d.rid = 0

    def _urgent(self) -> None:
        """Sync mode: commit what changed at the end of this loop iteration (if no ack path did it first)."""
        if self.sync and not self._commit_soon:
            self._commit_soon = True
            self.loop.call_soon(self._commit_now)

    def _commit_now(self) -> None:
        self._commit_soon = False
        if self.store is not None and self.store.urgent:
            self.store.commit()

    async def _commit_loop(self) -> None:
        assert self.store is not None
        while True:
            await asyncio.sleep(self.config.persistence_interval)
            try:
                if self.store is not None:
                    self.store.commit()
            except Exception:  # never let the store take the broker down
                log.exception("persistence commit failed")

    # -- routing ---------------------------------------------------------------------------------

    def may_publish(self, username: str | None, client_id: str, topic: str) -> bool:
        """Clients may not publish to $-topics; the ACL (if any) decides the rest."""
        if topic.startswith("$"):
            return False
        return self.acl is None or self.acl.can_publish(username, client_id, topic)

    def may_subscribe(self, username: str | None, client_id: str, topic_filter: str) -> bool:
        """The ACL (if any) decides."""
        return self.acl is None or self.acl.can_subscribe(username, client_id, topic_filter)

    def publish(self, m: Message) -> int:
        """Store if retained, then deliver to every matching session once, at min(message, granted) QoS;
        returns the number of sessions it went to (the routing work done)."""
        if m.retain:
            if not self.retained.put(m):
                log.warning("retained store full (%d): %s not kept", self.config.max_retained, m.topic)
            elif self.store is not None and not m.topic.startswith("$"):
                if m.payload:
                    self.store.put_retained(m.topic, m.payload, m.qos)
                else:
                    self.store.del_retained(m.topic)
                self._urgent()
        targets = self.subs.match(m.topic)
        if not targets:
            return 0
        sessions = self.sessions
        mq = m.qos
        for cid, sq in targets.items():
            s = sessions.get(cid)
            if s is None:
                continue
            d = Delivery(m, sq if sq < mq else mq)
            conn = s.connection
            if conn is not None and conn.connected and not conn.closing:
                conn.deliver(d)
            elif d.qos:  # offline persistent sessions keep QoS 1/2 only (spec 3.1.2.4)
                if s.stored:
                    self.track(s, d)
                self.enqueue(s, d)
        return len(targets)

    def flush_dirty(self) -> None:
        """Write every connection's queued output."""
        self.flush_pending = False
        dirty = self.dirty
        if dirty:
            self.dirty = []
            for c in dirty:
                if c._flush_scheduled:
                    c._flush()

    def publish_will(self, will: Message, username: str | None, client_id: str) -> None:
        """Publish a will message if the ACL lets its owner publish there."""
        if self.may_publish(username, client_id, will.topic):
            self.publish(will)
        else:
            self.stats.publish_denied += 1

    def make_room(self) -> bool:
        """Keep the session table under max_sessions for one new session: evict the least recently
        connected offline one; False when every stored session is connected."""
        if len(self.sessions) < self.config.max_sessions:
            return True
        for s in self.sessions.values():
            if s.connection is None:
                log.info("session limit %d: forgetting offline session %r (%d queued message(s))",
                         self.config.max_sessions, s.client_id, len(s.queue))
                self.stats.messages_dropped += len(s.queue)
                self.discard_session(s)
                return True
        return False

    def discard_session(self, s: Session) -> None:
        """Forget a session and its subscriptions."""
        for f in s.subscriptions:
            self.subs.remove(f, s.client_id)
        s.subscriptions.clear()
        if self.sessions.get(s.client_id) is s:
            del self.sessions[s.client_id]
        if s.stored and self.store is not None:
            s.stored = False
            self.store.del_session(s.client_id)

    # -- $SYS ------------------------------------------------------------------------------------

    def sys_values(self) -> dict[str, str]:
        """The $SYS/broker/... topics and their current values."""
        st = self.stats
        connected = sum(1 for c in self.connections if c.connected and not c.closing)
        vals = {
            "version": VERSION,
            "uptime": f"{int(time.monotonic() - self.started)} seconds",
            "clients/connected": str(connected),
            "clients/total": str(len(self.sessions)),
            "subscriptions/count": str(len(self.subs)),
            "retained messages/count": str(len(self.retained)),
        }
        for f in fields(st):
            vals[f.name.replace("_", "/", 1)] = str(getattr(st, f.name))
        return vals

    def publish_sys(self) -> None:
        """Publish every changed $SYS value, retained, at QoS 0."""
        for key, value in self.sys_values().items():
            if self._sys_last.get(key) == value:
                continue
            self._sys_last[key] = value
            self.publish(Message(f"$SYS/broker/{key}", value.encode(), 0, True))

    async def _sys_loop(self) -> None:
        while True:
            try:
                self.publish_sys()
            except Exception:  # never let $SYS bookkeeping take the broker down
                log.exception("$SYS publish failed")
            await asyncio.sleep(self.config.sys_interval)
