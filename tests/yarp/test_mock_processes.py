"""The YARP mocks as processes (``ferhal-mock yarp-server``, ``ferhal-mock icub-yarp``), and hostile input to
the mock's ports and to ferhal.yarp's InputPort: a bad peer loses its connection, nobody else notices."""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from ferhal.firmware_mocks.icub_yarp import IcubYarpMock
from ferhal.firmware_mocks.yarp_names import YarpNameServer
from ferhal.yarp import NameServer, Vocab, YarpError, connect
from ferhal.yarp.server import InputPort

MOCK = [sys.executable, "-m", "ferhal.firmware_mocks.cli"]


def start(argv: list[str], env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(MOCK + argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@pytest.fixture
def procs() -> Iterator[list[subprocess.Popen[str]]]:
    started: list[subprocess.Popen[str]] = []
    yield started
    for p in started:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_mock_processes_and_quit(procs: list, tmp_path: Path) -> None:
    names = start(["yarp-server", "--port", "0"])  # any free port, read back from its yarp.conf line
    procs.append(names)
    assert names.stdout is not None
    line = names.stdout.readline()
    host, port_text, word = line.split()
    port = int(port_text)
    assert (host, word) == ("127.0.0.1", "yarp") and 0 < port < 65536 and line == f"127.0.0.1 {port} yarp\n"
    (tmp_path / "yarp.conf").write_text(f"127.0.0.1 {port} yarp\n")
    env = dict(os.environ, YARP_CONFIG_HOME=str(tmp_path))
    face = start(["icub-yarp", "--text"], env=env)  # the name server from yarp.conf
    procs.append(face)
    assert face.stdout is not None
    first, second = face.stdout.readline().split(), face.stdout.readline().split()
    assert [first[0], second[0]] == ["/icub/face/emotions/in", "/icub/face/raw/in"]
    with connect("/icub/face/emotions/in", f"127.0.0.1:{port}") as conn:
        assert conn.rpc(["set", "all", "hap"]) == [Vocab("ok")]
        assert conn.rpc(["quit"]) == [Vocab("fail"), Vocab("bye")]  # and emotionInterface stops
    assert face.wait(timeout=20) == 0
    out = face.stdout.read()
    assert "quit received" in out


def test_mock_without_a_name_server_is_a_usage_error(tmp_path: Path) -> None:
    env = dict(os.environ, YARP_CONFIG_HOME=str(tmp_path))  # no yarp.conf there
    proc = subprocess.run(MOCK + ["icub-yarp"], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "yarp.conf" in proc.stderr and "Traceback" not in proc.stderr


GARBAGE = [
    b"GET / HTTP/1.0\r\n\r\n",                                          # not a carrier
    bytes.fromhex("59 41 E4 1E 00 00 52 50") + struct.pack("<i", 0x7FFFFFFF),  # absurd sender name
    bytes.fromhex("59 41 E4 1E 00 00 52 50") + struct.pack("<i", 3) + b"/x\0"
    + b"YA\x0a\0\0\0RP" + bytes([2, 1]) + b"\xff" * 8 + struct.pack("<iii", 8, 0x7FFFFFF0, 0),  # absurd block
    bytes.fromhex("59 41 E4 1E 00 00 52 50") + struct.pack("<i", 3) + b"/x\0"
    + b"YA\x0a\0\0\0RP" + bytes([1, 1]) + b"\xff" * 8 + struct.pack("<ii", 16, 0)
    + b"\0\0\0\0~D\0\x01" + struct.pack("<ii", 999, 1),               # a bottle with a bad tag
]


def _send_garbage(host: str, port: int, data: bytes) -> None:
    with socket.create_connection((host, port), timeout=5) as s:
        s.sendall(data)
        s.settimeout(2)
        try:
            while s.recv(4096):
                pass
        except (TimeoutError, OSError):
            pass


@pytest.mark.parametrize("data", GARBAGE, ids=["http", "name-length", "block-length", "bad-tag"])
def test_garbage_to_the_mock_and_to_an_input_port(data: bytes, face: IcubYarpMock, names: YarpNameServer,
                                                  server: str) -> None:
    got: list[list] = []
    port = InputPort("/ferhal/in", NameServer("127.0.0.1", names.port), got.append)
    try:
        assert face.emotions_port is not None
        _send_garbage("127.0.0.1", face.emotions_port.port, data)
        _send_garbage("127.0.0.1", port.port, data)
        with connect("/icub/face/emotions/in", server) as conn:  # both still serve others
            assert conn.rpc(["set", "all", "sad"]) == [Vocab("ok")]
        with connect("/ferhal/in", server) as conn:
            conn.write(["hap", 0.5])
            deadline = time.monotonic() + 10
            while not got and time.monotonic() < deadline:
                time.sleep(0.02)
        assert got == [["hap", 0.5]]
    finally:
        port.close()


def test_input_port_answers_nothing_to_an_rpc(names: YarpNameServer, server: str) -> None:
    port = InputPort("/ferhal/in2", NameServer("127.0.0.1", names.port), lambda b: None)
    try:
        with connect("/ferhal/in2", server) as conn, pytest.raises(YarpError, match="not an RPC port"):
            conn.rpc(["x"])
    finally:
        port.close()


def test_mock_text_carrier(face: IcubYarpMock) -> None:
    # docs/YARP.md "Text carrier": CONNACK name -> Welcome name; `d` then the bottle as a line -> [ok] + <ACK>
    assert face.emotions_port is not None
    with socket.create_connection(("127.0.0.1", face.emotions_port.port), timeout=5) as s:
        s.sendall(b"CONNACK /telnet\n")
        f = s.makefile("rb")
        assert f.readline() == b"Welcome /telnet\r\n"
        s.sendall(b"d\nset all hap\n")
        assert f.readline() == b"[ok]\r\n"
        assert f.readline() == b"<ACK>\r\n"
        s.sendall(b"d\nset mou \"not an emotion\"\n")
        assert f.readline() == b'[fail] "command not recognized"\r\n'
    assert face.face == {"L": 0x02, "R": 0x02, "M": 0x0B, "S": 0x70}


def test_mock_draws_the_face(face: IcubYarpMock, server: str, tmp_path: Path) -> None:
    blank = face.render_text()
    with connect("/icub/face/emotions/in", server) as conn:
        conn.rpc(["set", "all", "ang"])
    assert face.render_text() != blank
    face.write_png(tmp_path / "face.png")
    assert (tmp_path / "face.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
