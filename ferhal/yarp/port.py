"""A connection to one YARP port: RPC (``~d``) and streaming (``~D``) writes over the tcp carrier.

:class:`Connection` finds the port through the name server, connects lazily, and after any
failure drops the socket and asks the name server again on the next call, so a module that
restarted on another TCP port is found again. Every read has a deadline and a size bound.
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time
from collections.abc import Sequence

from ferhal.errors import ConfigError, DriverError

from . import carrier, names
from .bottle import MAX_BOTTLE_BYTES, BottleError, Item, encode, read_bottle, to_text
from .conf import NameServer, find_server, parse_server


class YarpError(DriverError):
    """A YARP port could not be reached, or broke the protocol, or did not answer in time."""


class NoReply(YarpError):
    """The port acknowledged an RPC but sent no reply bottle (it is not an RPC port: use write())."""


def _server(server: NameServer | str | None) -> NameServer:
    if server is None:
        return find_server()
    if isinstance(server, NameServer):
        return server
    return parse_server(server)


class Connection:
    """One outgoing connection to the YARP port ``name``; thread-safe; a context manager."""

    def __init__(self, name: str, server: NameServer | str | None = None, *, sender: str | None = None,
                 timeout: float = 2.0) -> None:
        self.name = names.check_port_name(name)
        if not isinstance(timeout, int | float) or not 0 < timeout <= 3600:
            raise ConfigError(f"timeout = {timeout!r}: must be a number of seconds in (0, 3600]")
        self.server = _server(server)
        self.sender = names.check_port_name(sender or f"/ferhal/{os.getpid()}/{id(self):x}", "sender")
        self.timeout = float(timeout)
        self.contact: names.Contact | None = None
        self._sock: socket.socket | None = None
        self._buf = bytearray()
        self._lock = threading.RLock()
        #: counters: connects (including reconnects), messages sent, name queries
        self.stats = {"connects": 0, "messages": 0, "queries": 0}

    # -- public API -------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        """True while a socket to the port is open."""
        return self._sock is not None

    def alive(self) -> bool:
        """False when the open socket was closed by the peer (or there is none); never blocks."""
        with self._lock:
            sock = self._sock
            if sock is None:
                return False
            try:
                ready, _, _ = select.select([sock], [], [], 0)
                if not ready:
                    return True
                data = sock.recv(1, socket.MSG_PEEK)
            except (OSError, ValueError):
                data = b""
            if not data:
                self._drop()
                return False
            return True  # unexpected bytes; the next call will read and judge them

    def connect(self) -> names.Contact:
        """Query the name server and connect now (calls connect lazily otherwise)."""
        with self._lock:
            self._ensure()
            assert self.contact is not None
            return self.contact

    def rpc(self, bottle: Sequence[Item], timeout: float | None = None) -> list[Item]:
        """Send ``bottle`` as an RPC (``~d``) and return the reply bottle."""
        with self._lock:
            sock = self._ensure()
            try:
                sock.settimeout(self.timeout if timeout is None else timeout)
                self._buf.clear()  # nothing is owed from before this call
                sock.sendall(carrier.bottle_message(encode(bottle), reply=True))
                self.stats["messages"] += 1
                head = self._exact(sock, 2)
                if head == b"YA":  # the ack came first: no reply bottle
                    self._ack(sock, head)
                    raise NoReply(f"YARP port {self.name} sent no reply to {to_text(bottle)!r}: "
                                  "it is not an RPC port")
                pending = bytearray(head)

                def read(n: int) -> bytes:
                    out = bytes(pending[:n])
                    del pending[:n]
                    return out + self._exact(sock, n - len(out)) if len(out) < n else out

                reply = read_bottle(read, MAX_BOTTLE_BYTES)
                self._ack(sock, self._exact(sock, 2))
                return reply
            except NoReply:
                raise
            except (OSError, BottleError, carrier.CarrierError) as exc:
                self._drop()
                raise self._error("RPC", exc) from exc

    def write(self, bottle: Sequence[Item], timeout: float | None = None) -> None:
        """Stream ``bottle`` (``~D``: no reply) and wait for the carrier's ack."""
        with self._lock:
            sock = self._ensure()
            try:
                sock.settimeout(self.timeout if timeout is None else timeout)
                self._buf.clear()
                sock.sendall(carrier.bottle_message(encode(bottle), reply=False))
                self.stats["messages"] += 1
                self._ack(sock, self._exact(sock, 2))
            except (OSError, BottleError, carrier.CarrierError) as exc:
                self._drop()
                raise self._error("write", exc) from exc

    def close(self) -> None:
        """Say goodbye to the port and close the socket; idempotent (a later call reconnects)."""
        with self._lock:
            sock = self._sock
            if sock is not None:
                try:
                    sock.settimeout(0.2)
                    sock.sendall(carrier.GOODBYE)
                except OSError:
                    pass
            self._drop()

    def __enter__(self) -> Connection:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ------------------------------------------------------------------------------

    def _error(self, what: str, exc: BaseException) -> YarpError:
        if isinstance(exc, TimeoutError | socket.timeout):
            return YarpError(f"YARP port {self.name}: no answer to {what} within {self.timeout:g} s")
        if isinstance(exc, BottleError | carrier.CarrierError):
            return YarpError(f"YARP port {self.name}: bad data from the port ({exc})")
        return YarpError(f"YARP port {self.name}: connection lost during {what} ({exc})")

    def _exact(self, sock: socket.socket, n: int) -> bytes:
        """Exactly ``n`` bytes, read in large chunks (bytes past a message wait in ``_buf`` for the next read).

        The buffer stays below ``n`` + one chunk: it only grows while it holds fewer than ``n`` bytes,
        and every ``n`` asked for is bounded (a bottle's length by MAX_BOTTLE_BYTES, an ack's by MAX_ACK_BYTES).
        """
        buf = self._buf
        while len(buf) < n:
            chunk = sock.recv(65536)
            if not chunk:
                raise ConnectionResetError(f"port closed the connection after {len(buf)} of {n} bytes")
            buf += chunk
        out = bytes(buf[:n])
        del buf[:n]
        return out

    def _ack(self, sock: socket.socket, head: bytes) -> None:
        extra = carrier.check_yarp_frame(head + self._exact(sock, 6), "ack")
        if not 0 <= extra <= carrier.MAX_ACK_BYTES:
            raise carrier.CarrierError(f"ack announces {extra} extra bytes")
        if extra:
            self._exact(sock, extra)

    def _ensure(self) -> socket.socket:
        if self._sock is not None:
            return self._sock
        self.stats["queries"] += 1
        contact = names.query(self.server, self.name, timeout=self.timeout)
        if contact is None:
            raise YarpError(f"YARP port {self.name} is not registered with the name server {self.server}")
        if contact.carrier not in ("tcp", "fast_tcp", "text", "text_ack", "udp", "mcast", "shmem"):
            raise YarpError(f"YARP port {self.name}: unknown carrier {contact.carrier!r}")
        deadline = time.monotonic() + self.timeout
        try:
            sock = socket.create_connection((contact.host, contact.port), timeout=self.timeout)
        except OSError as exc:
            raise YarpError(f"YARP port {self.name} at {contact.host}:{contact.port} unreachable "
                            f"({exc.strerror or exc})") from exc
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(max(0.01, deadline - time.monotonic()))
            sock.sendall(carrier.hello(self.sender))
            carrier.check_yarp_frame(self._exact(sock, 8), "header reply")
        except (OSError, carrier.CarrierError) as exc:
            sock.close()
            raise self._error("connect", exc) from exc
        self._sock = sock
        self.contact = contact
        self.stats["connects"] += 1
        return sock

    def _drop(self) -> None:
        self._buf.clear()
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.close()
            except OSError:
                pass


def connect(name: str, server: NameServer | str | None = None, **kwargs: object) -> Connection:
    """A connection to the YARP port ``name`` (the name server from ``yarp.conf`` unless ``server``)."""
    conn = Connection(name, server, **kwargs)  # type: ignore[arg-type]
    conn.connect()
    return conn


__all__ = ["Connection", "NoReply", "YarpError", "connect"]
