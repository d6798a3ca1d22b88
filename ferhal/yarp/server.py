"""A YARP input port: registered with the name server, serving the tcp carrier, bottles to a callback.

What a YARP module's output connects to (``yarp connect /their/out /ferhal/in``, or their
``yarp write /w /ferhal/in``). Only the binary ``tcp`` carrier is served; everything read is
bounded (sender name, block count and sizes, bottle limits), and a peer that breaks the protocol
loses its connection without affecting the others.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
from collections.abc import Callable

from . import names
from .bottle import MAX_BOTTLE_BYTES, BottleError, Item, decode
from .carrier import MAX_NAME_BYTES, TCP_HEADER
from .conf import NameServer

log = logging.getLogger(__name__)

MAX_CONNECTIONS = 16
MAX_BLOCKS = 32
FAST_TCP_HEADER = b"YA\x64\x1e\x00\x00RP"
ACK = b"YA\0\0\0\0RP"


class InputPort:
    """Port ``name`` on ``host``: each bottle that arrives is given to ``on_bottle(bottle)``; ``close()`` ends it."""

    def __init__(self, name: str, server: NameServer, on_bottle: Callable[[list[Item]], None],
                 host: str = "127.0.0.1") -> None:
        self.name = names.check_port_name(name)
        self.server = server
        self.on_bottle = on_bottle
        self._listener = socket.create_server((host, 0))
        self.host, self.port = host, self._listener.getsockname()[1]
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._closed = False
        #: counters: bottles delivered, connections refused or dropped for bad data
        self.stats = {"bottles": 0, "bad": 0, "refused": 0}
        names.register(server, self.name, host, self.port)
        threading.Thread(target=self._accept, name=f"yarp in {name}", daemon=True).start()

    def close(self) -> None:
        """Unregister, stop listening and drop every connection; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            conns = list(self._conns)
        try:
            names.unregister(self.server, self.name)
        except names.NameServerError:
            pass
        for s in (self._listener, *conns):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:
                return
            with self._lock:
                if self._closed or len(self._conns) >= MAX_CONNECTIONS:
                    self.stats["refused"] += 1
                    conn.close()
                    continue
                self._conns.add(conn)
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            conn.settimeout(None)
            self._session(conn)
        except (OSError, BottleError, ValueError) as exc:
            self.stats["bad"] += 1
            log.debug("%s: connection dropped: %s", self.name, exc)
        finally:
            with self._lock:
                self._conns.discard(conn)
            conn.close()

    @staticmethod
    def _exact(conn: socket.socket, n: int) -> bytes:
        data = bytearray()
        while len(data) < n:
            chunk = conn.recv(min(65536, n - len(data)))
            if not chunk:
                raise ConnectionResetError("peer closed")
            data += chunk
        return bytes(data)

    def _i32(self, conn: socket.socket) -> int:
        return int(struct.unpack("<i", self._exact(conn, 4))[0])

    def _session(self, conn: socket.socket) -> None:
        head = self._exact(conn, 8)
        if head not in (TCP_HEADER, FAST_TCP_HEADER):
            raise ValueError(f"not the tcp carrier: {head!r}")
        acks = head == TCP_HEADER
        n = self._i32(conn)
        if not 0 < n <= MAX_NAME_BYTES:
            raise ValueError(f"sender name of {n} bytes")
        self._exact(conn, n)
        conn.sendall(b"YA" + struct.pack("<H", self.port & 0xFFFF) + b"\0\0RP")
        while True:
            frame = self._exact(conn, 8)
            if frame != b"YA\x0a\x00\x00\x00RP":
                raise ValueError(f"bad message header {frame!r}")
            index = self._exact(conn, 10)
            blocks, replies = index[0], index[1]
            if blocks > MAX_BLOCKS or replies > MAX_BLOCKS:
                raise ValueError(f"{blocks} blocks, {replies} replies")
            lengths = [self._i32(conn) for _ in range(blocks)]
            for _ in range(replies):
                self._i32(conn)
            if any(x < 0 for x in lengths) or sum(lengths) > MAX_BOTTLE_BYTES + 64:
                raise ValueError(f"block lengths {lengths}")
            payload = b"".join(self._exact(conn, x) for x in lengths)
            if len(payload) < 8 or payload[4:5] != b"~":
                raise ValueError("message without a port command")
            kind = payload[5:6]
            if kind == b"\0" and payload[8:9] == b"q":
                return
            if kind in (b"d", b"D"):
                bottle = decode(payload[8:])
                self.stats["bottles"] += 1
                try:
                    self.on_bottle(bottle)
                except Exception:  # a consumer's bug must not end the connection
                    log.exception("%s: bottle handler failed", self.name)
            if acks:
                conn.sendall(ACK)


__all__ = ["InputPort"]
