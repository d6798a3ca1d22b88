"""A YARP port connection against ports that misbehave: odd acks, floods, resets, unknown carriers, no port at all.

The peer here is a scripted tcp-carrier receiver written from docs/YARP.md ("Port connections"):
it answers the 8-byte handshake with ``YA <port> RP`` and then does what each test tells it.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
from collections.abc import Callable, Iterator

import pytest

from ferhal import ConfigError
from ferhal.firmware_mocks.yarp_names import YarpNameServer
from ferhal.yarp.port import Connection, YarpError

#: docs/YARP.md: the tcp-with-acks carrier header, and the message header before the 10-byte index
TCP_WITH_ACKS = bytes.fromhex("59 41 E4 1E 00 00 52 50")
MESSAGE_HEADER = b"YA\x0a\x00\x00\x00RP"


def _frame(value: int) -> bytes:
    return b"YA" + struct.pack("<i", value) + b"RP"


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    out = b""
    while len(out) < n:
        chunk = conn.recv(n - len(out))
        if not chunk:
            raise ConnectionError("sender went away")
        out += chunk
    return out


def _read_message(conn: socket.socket) -> list[bytes]:
    """One message as docs/YARP.md lays it out: header, index, block lengths, reply length, blocks."""
    assert _recv_exact(conn, 8) == MESSAGE_HEADER
    index = _recv_exact(conn, 10)
    lengths = struct.unpack(f"<{index[0]}i", _recv_exact(conn, 4 * index[0]))
    _recv_exact(conn, 4)
    return [_recv_exact(conn, n) for n in lengths]


class ScriptedPort:
    """A receiving YARP port on loopback; ``behaviour(conn, blocks)`` answers each message."""

    def __init__(self, behaviour: Callable[[socket.socket, list[bytes]], None]) -> None:
        self.behaviour = behaviour
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.senders: list[str] = []
        self.messages: list[list[bytes]] = []
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        for _ in range(8):
            try:
                conn, _ = self.listener.accept()
            except OSError:
                return
            with conn:
                conn.settimeout(10)
                try:
                    assert _recv_exact(conn, 8) == TCP_WITH_ACKS
                    (n,) = struct.unpack("<i", _recv_exact(conn, 4))
                    self.senders.append(_recv_exact(conn, n)[:-1].decode())
                    conn.sendall(_frame(self.port))
                    for _ in range(8):
                        blocks = _read_message(conn)
                        self.messages.append(blocks)
                        if self.behaviour(conn, blocks) is False:
                            break
                except (ConnectionError, OSError):
                    continue

    def close(self) -> None:
        try:
            self.listener.shutdown(socket.SHUT_RDWR)  # wakes the accept (close alone does not)
        except OSError:
            pass
        self.listener.close()
        self._thread.join(5)


@pytest.fixture
def port_with(names: YarpNameServer) -> Iterator[Callable[..., ScriptedPort]]:
    made: list[ScriptedPort] = []

    def make(behaviour: Callable[[socket.socket, list[bytes]], None], name: str = "/test/in") -> ScriptedPort:
        p = ScriptedPort(behaviour)
        names.answer(f"NAME_SERVER register {name} tcp 127.0.0.1 {p.port}")
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()


def test_an_ack_with_extra_bytes_is_read_whole_and_the_next_write_works(port_with, server: str) -> None:
    def ack_with_extra(conn: socket.socket, blocks: list[bytes]) -> None:
        conn.sendall(_frame(3) + b"xyz")

    port = port_with(ack_with_extra)
    with Connection("/test/in", server, sender="/test/out") as conn:
        conn.write(["set", "mou", "hap"])
        conn.write(["set", "mou", "sad"])
        assert conn.stats == {"connects": 1, "messages": 2, "queries": 1}
    assert port.senders == ["/test/out"]
    assert [m[0] for m in port.messages[:2]] == [b"\0\0\0\0~D\0\x01"] * 2  # streaming: ~D


def test_an_ack_announcing_a_negative_length_is_bad_data(port_with, server: str) -> None:
    port_with(lambda conn, blocks: conn.sendall(_frame(-1)))
    with Connection("/test/in", server) as conn:
        with pytest.raises(YarpError) as info:
            conn.write(["set", "all", "hap"])
        assert str(info.value) == "YARP port /test/in: bad data from the port (ack announces -1 extra bytes)"
        assert not conn.connected


def test_a_port_that_hangs_up_during_a_write_is_a_lost_connection(port_with, server: str) -> None:
    port_with(lambda conn, blocks: False)  # reads the message, then closes without an ack
    with Connection("/test/in", server) as conn:
        with pytest.raises(YarpError) as info:
            conn.write(["set", "all", "hap"])
        assert str(info.value) == ("YARP port /test/in: connection lost during write "
                                   "(port closed the connection after 0 of 2 bytes)")
        assert not conn.connected


def test_alive_with_unexpected_bytes_waiting_is_still_alive(port_with, server: str) -> None:
    sent = threading.Event()

    def ack_then_chatter(conn: socket.socket, blocks: list[bytes]) -> None:
        conn.sendall(_frame(0))
        threading.Event().wait(0.3)  # after the sender has read the ack
        conn.sendall(b"??")  # two bytes nobody asked for
        sent.set()

    port_with(ack_then_chatter)
    with Connection("/test/in", server) as conn:
        conn.write(["set", "all", "hap"])
        assert sent.wait(10)
        ready, _, _ = select.select([conn._sock], [], [], 5)
        assert ready  # the chatter is waiting on the socket
        assert conn.alive() is True and conn.connected  # bytes are not a hang-up; the next call judges them


def test_close_after_the_port_reset_the_connection_is_quiet(port_with, server: str) -> None:
    def reset(conn: socket.socket, blocks: list[bytes]) -> bool:
        conn.sendall(_frame(0))
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        return False

    port_with(reset)
    conn = Connection("/test/in", server)
    conn.write(["set", "all", "hap"])
    for _ in range(100):  # until the reset has arrived
        if not conn.alive():
            break
        threading.Event().wait(0.02)
    conn.close()
    conn.close()
    assert not conn.connected


def test_an_unknown_carrier_is_named(names: YarpNameServer, server: str) -> None:
    names.answer("NAME_SERVER register /odd/in pigeon 127.0.0.1 10999")
    with pytest.raises(YarpError) as info:
        Connection("/odd/in", server).connect()
    assert str(info.value) == "YARP port /odd/in: unknown carrier 'pigeon'"


def test_a_registered_port_nobody_listens_on_is_unreachable(names: YarpNameServer, server: str) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead = s.getsockname()[1]  # bound, never listening: connecting is refused
        names.answer(f"NAME_SERVER register /gone/in tcp 127.0.0.1 {dead}")
        with pytest.raises(YarpError) as info:
            Connection("/gone/in", server).connect()
    assert str(info.value) == f"YARP port /gone/in at 127.0.0.1:{dead} unreachable (Connection refused)"


@pytest.mark.parametrize("timeout", [0, -1, 3601, "2"])
def test_a_bad_timeout_is_a_config_error(timeout: object, server: str) -> None:
    with pytest.raises(ConfigError) as info:
        Connection("/test/in", server, timeout=timeout)  # type: ignore[arg-type]
    assert str(info.value) == f"timeout = {timeout!r}: must be a number of seconds in (0, 3600]"


def test_without_a_server_the_yarp_conf_file_names_it(port_with, names: YarpNameServer, tmp_path,
                                                      monkeypatch) -> None:
    port_with(lambda conn, blocks: conn.sendall(_frame(0)))
    (tmp_path / "yarp.conf").write_text(f"127.0.0.1 {names.port} yarp\n")
    monkeypatch.setenv("YARP_CONFIG_HOME", str(tmp_path))
    monkeypatch.delenv("YARP_NAMESPACE", raising=False)
    with Connection("/test/in") as conn:
        assert conn.connect().port == conn.contact.port
        conn.write(["set", "all", "hap"])
    assert "query /test/in" in names.requests
