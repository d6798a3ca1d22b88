"""The YARP mocks' own wire code against the byte layouts of docs/YARP.md: bottles, text bottles, the tcp
carrier's message framing, the yarp.conf lookup and a NAME_SERVER request, with the errors the mocks give."""

from __future__ import annotations

import socket
import struct
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from ferhal.firmware_mocks import yarp_wire as w
from ferhal.firmware_mocks.yarp_wire import Vocab, WireError

OK_BOTTLE = bytes.fromhex("09 01 00 00 01 00 00 00 6F 6B 00 00")  # [ok] as real YARP sends it (docs/YARP.md)


def _list(tag: int, count: int) -> bytes:
    return struct.pack("<ii", tag, count)


def test_pack_sends_the_generic_tagged_form() -> None:
    assert w.pack([Vocab("ok")]) == bytes.fromhex("00 01 00 00 01 00 00 00 09 00 00 00 6F 6B 00 00")
    assert w.pack(["set", 7, 0.5, ["x"]]) == (
        _list(256, 4)
        + struct.pack("<ii", 4, 3) + b"set"
        + struct.pack("<ii", 1, 7)
        + struct.pack("<id", 10, 0.5)
        + _list(256, 1) + struct.pack("<ii", 4, 1) + b"x"
    )


@pytest.mark.parametrize(("item", "message"), [(True, "no booleans"), (None, "cannot send None")])
def test_pack_refuses_what_it_cannot_send(item: object, message: str) -> None:
    with pytest.raises(WireError, match=f"^{message}$"):
        w.pack([item])


def test_unpack_reads_real_yarp_forms() -> None:
    assert w.unpack(OK_BOTTLE) == ["ok"] and isinstance(w.unpack(OK_BOTTLE)[0], Vocab)
    all_strings = bytes.fromhex("04 01 00 00") + struct.pack("<i", 2) + struct.pack("<i", 3) + b"set" \
        + struct.pack("<i", 4) + b"hap\0"  # YARP 2 strings carry a NUL: stripped
    assert w.unpack(all_strings) == ["set", "hap"]
    generic = (_list(256, 4) + struct.pack("<iq", 17, -(1 << 40)) + struct.pack("<ii", 12, 2) + b"\x00\xff"
               + struct.pack("<id", 10, -2.25) + struct.pack("<i", 256 + 1) + struct.pack("<iii", 2, 5, 6))
    assert w.unpack(generic) == [-(1 << 40), b"\x00\xff", -2.25, [5, 6]]


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (OK_BOTTLE + b"\0", "trailing bytes after bottle"),
        (struct.pack("<ii", 4, 1), "bottle starts with tag 4"),
        (_list(256, -1), "bad count -1"),
        (_list(256, 1000), "bad count 1000"),
        (_list(256, 1) + struct.pack("<i", 10) + b"\0" * 4, "truncated"),
        (_list(256, 1) + struct.pack("<i", 17) + b"\0" * 4, "truncated"),
        (_list(256, 1) + struct.pack("<ii", 4, 100) + b"ab", "bad length 100"),
        (_list(256, 1) + struct.pack("<ii", 4, -1), "bad length -1"),
        (_list(256, 1) + struct.pack("<ii", 32, 1), "tag 32 not understood"),  # INT8: not needed by a face
        (b"\x00\x01", "truncated"),
    ],
)
def test_unpack_refuses_malformed_bottles(data: bytes, message: str) -> None:
    with pytest.raises(WireError, match=f"^{message}$"):
        w.unpack(data)


def _nested(depth: int) -> bytes:
    """A generic bottle holding ``depth`` lists inside each other around the int 7."""
    return _list(256, 1) + struct.pack("<ii", 256, 1) * depth + struct.pack("<ii", 1, 7)


def test_nesting_is_bounded_with_a_wire_error() -> None:
    value: list = [7]
    for _ in range(8):
        value = [value]
    assert w.unpack(_nested(8)) == value
    assert w.unpack(w.pack(value)) == value
    with pytest.raises(WireError, match="^too deep$"):
        w.unpack(_nested(9))
    with pytest.raises(WireError, match="^too deep$"):  # a hostile sender: a WireError, not a RecursionError
        w.unpack(_nested(5000))


def test_parse_text_reads_yarp_text_bottles() -> None:
    assert w.parse_text("set all hap\r\n") == ["set", "all", "hap"]
    got = w.parse_text(r'"two \"words\"" [ok] (1 2.5 (x)) 1e5 1.2.3 -3')
    assert got == ['two "words"', "ok", [1, 2.5, ["x"]], "1e5", "1.2.3", -3]
    assert isinstance(got[1], Vocab) and not isinstance(got[0], Vocab)
    assert w.parse_text("   ") == []


@pytest.mark.parametrize(
    ("line", "message"),
    [("a )", "unbalanced )"), ("(a (b)", "unbalanced ("), ('set "unterminated', "cannot read ' \"unterminated'")],
)
def test_parse_text_refusals(line: str, message: str) -> None:
    with pytest.raises(WireError) as err:
        w.parse_text(line)
    assert str(err.value) == message
    with pytest.raises(WireError):
        w.parse_text(line)


def test_show_text_is_yarp_text_form() -> None:
    assert w.show_text([Vocab("ok"), "/face/raw", "two words", 'a"b\\c', [1, 2.5], -4]) == (
        '[ok] /face/raw "two words" "a\\"b\\\\c" (1 2.5) -4'
    )
    assert w.parse_text(w.show_text(["two words", 'a"b', [3]])) == ["two words", 'a"b', [3]]


@pytest.fixture
def pair() -> Iterator[tuple[socket.socket, socket.socket]]:
    a, b = socket.socketpair()
    a.settimeout(10.0)
    b.settimeout(10.0)
    try:
        yield a, b
    finally:
        a.close()
        b.close()


def _message(blocks: list[bytes], header: bytes = b"YA\x0a\0\0\0RP") -> bytes:
    index = bytes([len(blocks), 1]) + b"\xff" * 8
    lengths = b"".join(struct.pack("<i", len(x)) for x in blocks)
    return header + index + lengths + struct.pack("<i", 0) + b"".join(blocks)


def test_read_message_joins_the_blocks(pair) -> None:
    a, b = pair
    command = b"\0\0\0\0~d\0\x01"
    b.sendall(_message([command, OK_BOTTLE]))
    assert w.read_message(a) == command + OK_BOTTLE
    b.sendall(_message([]))
    assert w.read_message(a) == b""


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        (b"YB\x0a\0\0\0RP", r"expected a message header, got b'YB\\n\\x00\\x00\\x00RP'"),
        (b"YA\x0c\0\0\0RP", "index header of 12 bytes"),
        (b"YA\x0a\0\0\0RP" + bytes([1, 1]) + b"\xff" * 8 + struct.pack("<ii", -1, 0), r"block lengths \(-1,\)"),
        (b"YA\x0a\0\0\0RP" + bytes([1, 1]) + b"\xff" * 8 + struct.pack("<ii", (1 << 20) + 1, 0),
         r"block lengths \(1048577,\)"),
    ],
)
def test_read_message_refusals(pair, raw: bytes, message: str) -> None:
    a, b = pair
    b.sendall(raw)
    with pytest.raises(WireError, match=f"^{message}$"):
        w.read_message(a)


def test_recv_helpers_on_a_closing_peer(pair) -> None:
    a, b = pair
    b.sendall(b"CONNACK /me\r\nab")
    assert w.recv_line(a) == "CONNACK /me"
    b.close()
    with pytest.raises(WireError, match="^peer closed$"):
        w.recv_exact(a, 3)


def test_recv_line_limits_and_peer_gone(pair) -> None:
    a, b = pair
    b.sendall(b"x" * 20)
    with pytest.raises(WireError, match="^line too long$"):
        w.recv_line(a, limit=10)
    b.sendall(b"half")
    b.close()
    with pytest.raises(WireError, match="^peer closed$"):
        w.recv_line(a)


def test_conf_server_follows_yarp_lookup_rule(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("YARP_CONFIG_HOME", "XDG_CONFIG_HOME", "YARP_NAMESPACE"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert w.conf_server() is None  # no file
    home = tmp_path / "home" / ".config" / "yarp"
    home.mkdir(parents=True)
    (home / "yarp.conf").write_text("10.0.0.5 10000 yarp\n")
    assert w.conf_server() == ("10.0.0.5", 10000)
    xdg = tmp_path / "xdg"
    (xdg / "yarp").mkdir(parents=True)
    (xdg / "yarp" / "yarp.conf").write_text("127.0.0.1 10001 yarp")
    monkeypatch.setenv("XDG_CONFIG_HOME", str(xdg))
    assert w.conf_server() == ("127.0.0.1", 10001)
    own = tmp_path / "own"
    own.mkdir()
    (own / "yarp.conf").write_text("127.0.0.2 10002 yarp")
    (own / "_x.conf").write_text("127.0.0.3 10003 yarp")
    monkeypatch.setenv("YARP_CONFIG_HOME", str(own))
    assert w.conf_server() == ("127.0.0.2", 10002)
    monkeypatch.setenv("YARP_NAMESPACE", "/root")
    assert w.conf_server() == ("127.0.0.2", 10002)
    monkeypatch.setenv("YARP_NAMESPACE", "/x")
    assert w.conf_server() == ("127.0.0.3", 10003)
    (own / "_x.conf").write_text("127.0.0.3 port yarp")
    assert w.conf_server() is None
    (own / "_x.conf").write_text("127.0.0.3")
    assert w.conf_server() is None


def _one_shot_server(reply: bytes) -> tuple[tuple[str, int], threading.Thread, list[bytes]]:
    srv = socket.create_server(("127.0.0.1", 0))
    srv.settimeout(10.0)
    got: list[bytes] = []

    def serve() -> None:
        with srv:
            conn, _ = srv.accept()
            with conn:
                conn.settimeout(10.0)
                got.append(conn.recv(4096))
                conn.sendall(reply)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    return srv.getsockname()[:2], t, got


def test_name_request_reads_up_to_the_end_marker() -> None:
    reply = b"registration name /p ip 127.0.0.1 port 10003 type tcp\r\n*** end of message\r\n"
    addr, t, got = _one_shot_server(reply)
    assert w.name_request(addr, "query /p") == reply.decode()
    t.join(10.0)
    assert got == [b"NAME_SERVER query /p\n"]


def test_name_request_ends_when_the_server_closes_early() -> None:
    addr, t, _ = _one_shot_server(b"registration name /p")
    assert w.name_request(addr, "query /p") == "registration name /p"
    t.join(10.0)
