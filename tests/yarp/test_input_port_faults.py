"""The YARP input port against hand-written senders: fast_tcp, broken messages, a full port, a failing handler.

Each sender is raw bytes on a socket, laid out by hand from docs/YARP.md ("Port connections",
"Bottles (binary)"), so the port is not checked against the package's own encoder.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from collections.abc import Iterator

import pytest

from ferhal.firmware_mocks.yarp_names import YarpNameServer
from ferhal.yarp.conf import NameServer
from ferhal.yarp.server import MAX_CONNECTIONS, InputPort

TCP_WITH_ACKS = bytes.fromhex("59 41 E4 1E 00 00 52 50")
FAST_TCP = bytes.fromhex("59 41 64 1E 00 00 52 50")
ACK = b"YA\0\0\0\0RP"
STREAM = b"\0\0\0\0~D\0\x01"
DISCONNECT = b"\x02\0\0\0\x7e\0\0\x01q\0"
#: the all-string bottle ["set", "mou", "hap"]: 04 01 00 00, count 3, then int32 length + bytes each
SET_MOU_HAP = bytes.fromhex("04 01 00 00 03 00 00 00") + b"".join(
    struct.pack("<i", 3) + w for w in (b"set", b"mou", b"hap"))


def _message(*blocks: bytes, count: int | None = None) -> bytes:
    n = len(blocks) if count is None else count
    return (b"YA\x0a\x00\x00\x00RP" + bytes([n, 1]) + b"\xff" * 8
            + b"".join(struct.pack("<i", len(b)) for b in blocks) + struct.pack("<i", 0) + b"".join(blocks))


def _recv_exact(s: socket.socket, n: int) -> bytes:
    out = b""
    while len(out) < n:
        try:
            chunk = s.recv(n - len(out))
        except ConnectionResetError:  # closed with our bytes unread: a hang-up all the same
            break
        if not chunk:
            break
        out += chunk
    return out


def _sender(port: InputPort, header: bytes = TCP_WITH_ACKS, name: bytes = b"/them/out") -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port.port), timeout=10)
    s.sendall(header + struct.pack("<i", len(name) + 1) + name + b"\0")
    reply = _recv_exact(s, 8)
    assert reply[:2] == b"YA" and reply[6:] == b"RP"
    return s


def _until(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


class Inbox:
    def __init__(self, fail: bool = False) -> None:
        self.bottles: list[list] = []
        self.fail = fail

    def __call__(self, bottle: list) -> None:
        self.bottles.append(bottle)
        if self.fail:
            raise RuntimeError("consumer bug")


@pytest.fixture
def inport(names: YarpNameServer) -> Iterator[tuple[InputPort, Inbox]]:
    inbox = Inbox()
    port = InputPort("/ferhal/in", NameServer("127.0.0.1", names.port), inbox)
    try:
        yield port, inbox
    finally:
        port.close()


def test_fast_tcp_bottles_are_delivered_without_acks(inport) -> None:
    port, inbox = inport
    s = _sender(port, FAST_TCP)
    with s:
        s.sendall(_message(STREAM, SET_MOU_HAP) + _message(STREAM, SET_MOU_HAP) + _message(DISCONNECT))
        assert _recv_exact(s, 8) == b""  # the port hangs up after the disconnect, and sent no ack before it
    assert inbox.bottles == [["set", "mou", "hap"]] * 2
    assert port.stats["bottles"] == 2 and port.stats["bad"] == 0


def test_a_failing_handler_keeps_the_connection_and_acks(inport, caplog) -> None:
    port, inbox = inport
    inbox.fail = True
    caplog.set_level(logging.ERROR, logger="ferhal.yarp.server")
    with _sender(port) as s:
        s.sendall(_message(STREAM, SET_MOU_HAP))
        assert _recv_exact(s, 8) == ACK
        s.sendall(_message(STREAM, SET_MOU_HAP))
        assert _recv_exact(s, 8) == ACK
    assert inbox.bottles == [["set", "mou", "hap"]] * 2
    assert [r.getMessage() for r in caplog.records] == ["/ferhal/in: bottle handler failed"] * 2


def test_a_port_command_that_is_not_a_bottle_is_acked_and_delivers_nothing(inport) -> None:
    port, inbox = inport
    with _sender(port) as s:
        s.sendall(_message(b"\x02\0\0\0~\0\0\x01x\0"))  # a text command other than 'q'
        assert _recv_exact(s, 8) == ACK
        s.sendall(_message(STREAM, SET_MOU_HAP))  # positive control: the connection still works
        assert _recv_exact(s, 8) == ACK
    assert inbox.bottles == [["set", "mou", "hap"]]


@pytest.mark.parametrize(("after_handshake", "what"), [
    (b"YA\x0b\x00\x00\x00RP" + bytes(10), "a bad message header"),
    (_message(STREAM, SET_MOU_HAP, count=33)[:18], "33 blocks (more than 32)"),
    (_message(b"hello!!!!"), "a message without a port command"),
    (b"YA\x0a\x00", "a sender that hangs up mid-message"),
])
def test_a_broken_message_drops_only_that_connection(inport, after_handshake: bytes, what: str) -> None:
    port, inbox = inport
    good = _sender(port)
    with _sender(port) as bad:
        bad.sendall(after_handshake)
        if what.startswith("a sender that hangs up"):
            bad.shutdown(socket.SHUT_WR)
        assert _recv_exact(bad, 8) == b"", what  # the port closed it
    assert _until(lambda: port.stats["bad"] == 1), what
    with good:
        good.sendall(_message(STREAM, SET_MOU_HAP))
        assert _recv_exact(good, 8) == ACK
    assert inbox.bottles == [["set", "mou", "hap"]]


def test_the_connection_beyond_the_bound_is_refused(inport) -> None:
    port, _inbox = inport
    assert MAX_CONNECTIONS == 16
    held = [_sender(port) for _ in range(MAX_CONNECTIONS)]
    try:
        extra = socket.create_connection(("127.0.0.1", port.port), timeout=10)
        with extra:
            extra.sendall(TCP_WITH_ACKS + struct.pack("<i", 2) + b"/x\0")
            assert _recv_exact(extra, 8) == b""
        assert _until(lambda: port.stats["refused"] == 1)
        held[0].sendall(_message(STREAM, SET_MOU_HAP))  # the ones inside still work
        assert _recv_exact(held[0], 8) == ACK
    finally:
        for s in held:
            s.close()


def test_close_twice_and_with_the_name_server_gone(names: YarpNameServer) -> None:
    port = InputPort("/ferhal/in2", NameServer("127.0.0.1", names.port), Inbox())
    assert "/ferhal/in2" in names.registry
    where = port.port
    names.close()  # the name server is gone: close still releases the port
    port.close()
    port.close()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", where), timeout=2).close()
