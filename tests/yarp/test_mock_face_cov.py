"""The iCub YARP face mock seen from a sender that gets things wrong (docs/YARP.md tcp carrier): bad headers,
messages without a port command, unknown command kinds, bad bottles, text-carrier noise; emotionInterface's
help/raw/brig answers; and the CLI's usage errors."""

from __future__ import annotations

import argparse
import socket
import struct

import pytest

from ferhal.firmware_mocks import icub_yarp
from ferhal.firmware_mocks.icub_yarp import IcubYarpMock
from ferhal.firmware_mocks.yarp_wire import ACK, Vocab, pack, recv_exact, recv_line

TCP_ACKS = bytes.fromhex("59 41 E4 1E 00 00 52 50")  # 'YA' 7777+131 'RP' (docs/YARP.md)


def _message(payload: bytes) -> bytes:
    return b"YA\x0a\0\0\0RP" + bytes([1, 1]) + b"\xff" * 8 + struct.pack("<ii", len(payload), 0) + payload


def _tcp(port: int, name: bytes = b"/tester") -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    sock.sendall(TCP_ACKS + struct.pack("<i", len(name) + 1) + name + b"\0")
    reply = recv_exact(sock, 8)
    assert reply[:2] == b"YA" and reply[6:] == b"RP" and struct.unpack("<H", reply[2:4])[0] == port
    return sock


def _closed(sock: socket.socket) -> bool:
    try:
        return sock.recv(1) == b""
    except ConnectionResetError:
        return True


def test_a_header_that_is_no_carrier_is_counted(face: IcubYarpMock) -> None:
    with socket.create_connection(("127.0.0.1", face.raw_port.port), timeout=10) as sock:
        sock.sendall(b"GET / HTTP/1.0\r\n\r\n")
        assert _closed(sock)
    assert face.wait_for(lambda m: m.errors == 1)


def test_a_sender_name_of_no_bytes_ends_the_connection(face: IcubYarpMock) -> None:
    with socket.create_connection(("127.0.0.1", face.raw_port.port), timeout=10) as sock:
        sock.sendall(TCP_ACKS + struct.pack("<i", 0))
        assert _closed(sock)


def test_unknown_kind_then_a_good_message(face: IcubYarpMock) -> None:
    with _tcp(face.raw_port.port) as sock:
        sock.sendall(_message(b"\0\0\0\0~x\0\x01" + pack(["L01"])))
        sock.sendall(_message(b"\0\0\0\0~D\0\x01" + pack(["M0A"])))
        assert recv_exact(sock, 8) == ACK  # one ack: for the good message only
        assert face.wait_for(lambda m: m.face["M"] == 0x0A)
    assert face.errors == 1 and face.face["L"] is None


def test_a_non_string_on_the_raw_port_is_counted(face: IcubYarpMock) -> None:
    with _tcp(face.raw_port.port) as sock:
        sock.sendall(_message(b"\0\0\0\0~D\0\x01" + pack([12])))
        assert recv_exact(sock, 8) == ACK
        sock.sendall(_message(b"\0\0\0\0~D\0\x01" + pack(["S5A"])))  # the positive control
        assert recv_exact(sock, 8) == ACK
    assert face.wait_for(lambda m: m.face["S"] == 0x5A)
    assert face.errors == 1


@pytest.mark.parametrize("payload", [b"\0\0", b"\0\0\0\0~d\0\x01" + b"\x01\x00\x00\x00"])
def test_a_message_without_a_command_or_bottle_is_counted_and_closes(face: IcubYarpMock, payload: bytes) -> None:
    with _tcp(face.raw_port.port) as sock:
        sock.sendall(_message(payload))
        assert _closed(sock)
    assert face.wait_for(lambda m: m.errors == 1)


def test_the_disconnect_command_ends_the_connection(face: IcubYarpMock) -> None:
    with _tcp(face.raw_port.port) as sock:
        sock.sendall(_message(b"\0\0\0\0~\0\0\x01" + b"x"))  # another text port command: ignored
        sock.sendall(_message(bytes.fromhex("02 00 00 00 7E 00 00 01") + b"q\0"))
        assert _closed(sock)
    assert face.errors == 0


def test_text_carrier_skips_noise_and_answers_rpc(face: IcubYarpMock) -> None:
    with socket.create_connection(("127.0.0.1", face.emotions_port.port), timeout=10) as sock:
        sock.sendall(b"CONNACK /tester\n")
        assert recv_line(sock) == "Welcome /tester"
        sock.sendall(b"hello\nd\nhelp\n")  # a line that is neither d nor D: skipped

        def until_ack() -> bytes:
            text = b""
            while not text.endswith(b"<ACK>\r\n"):
                chunk = sock.recv(1)
                assert chunk, "the mock closed before its ack"
                text += chunk
            return text

        assert until_ack().startswith(b"[many] ")
        sock.sendall(b"d\nset raw L42\n")
        assert until_ack() == b"[ok]\r\n<ACK>\r\n"
        sock.sendall(b"q\n")
        assert _closed(sock)
    assert face.face["L"] == 0x42
    assert face.rpc_log[-2:] == ["help", "set raw L42"]


def test_emotion_interface_raw_and_brightness(face: IcubYarpMock) -> None:
    assert face.respond(["help"])[0] == Vocab("many")
    assert face.respond(["set", "raw", "R11"]) == ["ok"]
    assert face.respond(["set", "brig", "3"]) == ["ok"]
    assert face.raw_strings("emotions")[-2:] == ["R11", "B03"]
    assert face.face["R"] == 0x11
    assert face.respond(["set", "col", "red"])[0] == Vocab("fail")  # no RFE board here


def test_wait_for_times_out_with_false(face: IcubYarpMock) -> None:
    assert face.wait_for(lambda m: m.face["L"] == 0x77, timeout=0.05) is False


@pytest.mark.parametrize("text", ["localhost", "localhost:x", ":10000", "h:0", "h:65536"])
def test_server_arg_wants_host_and_port(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="expected HOST:PORT"):
        icub_yarp._server_arg(text)
    assert icub_yarp._server_arg("127.0.0.1:10000") == ("127.0.0.1", 10000)


def test_cli_without_a_name_server_is_a_usage_error(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("YARP_CONFIG_HOME", str(tmp_path))  # no yarp.conf there
    monkeypatch.delenv("YARP_NAMESPACE", raising=False)
    assert icub_yarp.main([]) == 2
    assert capsys.readouterr().err == (
        "ferhal-mock icub-yarp: no YARP name server: give --yarp-server HOST:PORT or write yarp.conf\n"
    )


def test_cli_with_a_dead_name_server_is_a_runtime_error(capsys) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: connections are refused
        assert icub_yarp.main(["--yarp-server", f"127.0.0.1:{port}"]) == 1
    err = capsys.readouterr().err
    assert err == "ferhal-mock icub-yarp: cannot start (name server unreachable?): Connection refused\n"
