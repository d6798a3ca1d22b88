"""ferhal.yarp against the mock name server and face, and against hostile peers on loopback."""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from ferhal.firmware_mocks.icub_yarp import IcubYarpMock
from ferhal.firmware_mocks.yarp_names import YarpNameServer
from ferhal.yarp import Connection, NameServer, NameServerError, NoReply, Vocab, YarpError, connect, query, register

TCP_HEADER = bytes.fromhex("59 41 E4 1E 00 00 52 50")  # docs/YARP.md: tcp with acks


class Peer:
    """A TCP server on loopback whose every connection is handled by ``handler``; registered as ``name``."""

    def __init__(self, names: YarpNameServer, name: str, handler: Callable[[socket.socket], None]) -> None:
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.handler = handler
        self.received = bytearray()
        register(NameServer("127.0.0.1", names.port), name, "127.0.0.1", self.port)
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            threading.Thread(target=self._one, args=(conn,), daemon=True).start()

    def _one(self, conn: socket.socket) -> None:
        with conn:
            try:
                self.handler(conn)
            except OSError:
                pass

    def close(self) -> None:
        self.sock.close()


def handshake(conn: socket.socket) -> bytes:
    """Read the sender's header and name, answer the header reply; the name."""
    head = conn.recv(8, socket.MSG_WAITALL)
    assert head == TCP_HEADER
    n = struct.unpack("<i", conn.recv(4, socket.MSG_WAITALL))[0]
    name = conn.recv(n, socket.MSG_WAITALL)
    conn.sendall(b"YA\x10\x27\x00\x00RP")
    return name


def read_message(conn: socket.socket) -> bytes:
    head = conn.recv(8, socket.MSG_WAITALL)
    index = conn.recv(10, socket.MSG_WAITALL)
    assert head == b"YA\x0a\x00\x00\x00RP" and index[1:] == b"\x01" + b"\xff" * 8
    lengths = struct.unpack(f"<{index[0]}i", conn.recv(4 * index[0], socket.MSG_WAITALL))
    assert conn.recv(4, socket.MSG_WAITALL) == b"\0\0\0\0"
    return b"".join(conn.recv(n, socket.MSG_WAITALL) for n in lengths)


@pytest.fixture
def peers(names: YarpNameServer) -> Iterator[Callable[..., Peer]]:
    made: list[Peer] = []

    def make(name: str, handler: Callable[[socket.socket], None]) -> Peer:
        peer = Peer(names, name, handler)
        made.append(peer)
        return peer

    yield make
    for p in made:
        p.close()


def test_rpc_and_write_to_the_mock(face: IcubYarpMock, server: str, closing: Callable) -> None:
    emotions = closing(connect("/icub/face/emotions/in", server))
    assert emotions.rpc(["set", "all", "hap"]) == [Vocab("ok")]
    assert face.face == {"L": 0x02, "R": 0x02, "M": 0x0B, "S": 0x70}
    assert emotions.rpc(["get"]) == [Vocab("fail"), "command not recognized"]
    raw = closing(connect("/icub/face/raw/in", server))
    raw.write(["M66"])
    assert face.wait_for(lambda m: m.face["M"] == 0x66)
    with pytest.raises(NoReply, match="not an RPC port"):
        raw.rpc(["L01"])


def test_the_wire_bytes_of_an_rpc(names: YarpNameServer, server: str, peers: Callable, closing: Callable) -> None:
    got: dict[str, bytes] = {}

    def handler(conn: socket.socket) -> None:
        got["name"] = handshake(conn)
        got["payload"] = read_message(conn)
        conn.sendall(bytes.fromhex("09 01 00 00 01 00 00 00 6F 6B 00 00") + b"YA\0\0\0\0RP")
        conn.recv(100)

    peers("/p", handler)
    conn = closing(Connection("/p", server, sender="/me"))
    assert conn.rpc(["set", "all", "hap"]) == [Vocab("ok")]
    assert got["name"] == b"/me\0"
    # docs/YARP.md: the port command 00 00 00 00 '~' 'd' 00 01, then the bottle
    assert got["payload"][:8] == b"\0\0\0\0~d\0\x01"
    assert got["payload"][8:16] == bytes.fromhex("04 01 00 00 03 00 00 00")


def test_write_uses_the_streaming_command(names: YarpNameServer, server: str, peers: Callable,
                                          closing: Callable) -> None:
    got: list[bytes] = []

    def handler(conn: socket.socket) -> None:
        handshake(conn)
        got.append(read_message(conn))
        conn.sendall(b"YA\0\0\0\0RP")
        conn.recv(100)

    peers("/r", handler)
    closing(connect("/r", server)).write(["L02"])
    assert got[0] == b"\0\0\0\0~D\0\x01" + bytes.fromhex("04 01 00 00 01 00 00 00 03 00 00 00") + b"L02"


def test_unknown_port_and_dead_name_server(server: str, dead_port: Callable[[], int]) -> None:
    with pytest.raises(YarpError, match="/nobody is not registered"):
        connect("/nobody", server)
    with pytest.raises(NameServerError, match="unreachable.*yarpserver running"):
        connect("/x", f"127.0.0.1:{dead_port()}")


@pytest.mark.parametrize("behaviour, words", [
    ("bad-header-reply", "bad data"),
    ("absurd-length", "bad data"),
    ("garbage", "bad data"),
    ("hang", "no answer to RPC within 0.5 s"),
    ("vanish", "connection lost"),
])
def test_hostile_ports_are_clear_errors(behaviour: str, words: str, server: str, peers: Callable,
                                        closing: Callable) -> None:
    def handler(conn: socket.socket) -> None:
        if behaviour == "bad-header-reply":
            conn.recv(100)
            conn.sendall(b"HELLO!!!")
            time.sleep(2)
            return
        handshake(conn)
        read_message(conn)
        if behaviour == "absurd-length":
            conn.sendall(struct.pack("<iii", 260, 1, 0x7FFFFFF0))
        elif behaviour == "garbage":
            conn.sendall(b"\x01\x02\x03\x04" * 8)
        elif behaviour == "vanish":
            return
        time.sleep(2)

    peers("/bad", handler)
    conn = closing(Connection("/bad", server, timeout=0.5))
    start = time.monotonic()
    with pytest.raises(YarpError, match=words):
        conn.rpc(["set", "all", "hap"])
    assert time.monotonic() - start < 5  # bounded by the timeout, not by the peer
    assert not conn.connected


def test_name_server_that_never_ends_its_reply(peers: Callable, free_port: Callable) -> None:
    sock = socket.create_server(("127.0.0.1", 0))
    port = sock.getsockname()[1]

    def flood() -> None:
        conn, _ = sock.accept()
        with conn:
            try:
                for _ in range(100):
                    conn.sendall(b"x" * 4096)
            except OSError:
                pass

    threading.Thread(target=flood, daemon=True).start()
    try:
        with pytest.raises(NameServerError, match="longer than"):
            query(NameServer("127.0.0.1", port), "/p")
    finally:
        sock.close()


def test_reconnect_asks_the_name_server_again(face: IcubYarpMock, server: str, closing: Callable) -> None:
    conn = closing(connect("/icub/face/emotions/in", server))
    assert conn.rpc(["set", "all", "sad"]) == [Vocab("ok")]
    first = conn.contact
    face.restart()  # the module comes back on another TCP port
    assert face.emotions_port is not None and face.emotions_port.port != first.port
    replies = []
    for _ in range(2):  # the old connection fails once (or is noticed dead), then a fresh query finds the port
        try:
            replies.append(conn.rpc(["set", "all", "hap"]))
            break
        except YarpError:
            continue
    assert replies == [[Vocab("ok")]]
    assert conn.contact.port == face.emotions_port.port
    assert conn.stats["queries"] == 2


def test_alive_notices_a_closed_peer(face: IcubYarpMock, server: str, closing: Callable) -> None:
    conn = closing(connect("/icub/face/emotions/in", server))
    assert conn.alive()
    face.vanish()
    deadline = time.monotonic() + 10
    while conn.alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not conn.alive()
