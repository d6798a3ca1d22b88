"""The mock YARP name server's text protocol (docs/YARP.md "Name server"): register with chosen fields,
bad ports, list, unregister, unknown commands, blank lines over TCP, and its CLI's usage errors."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest

from ferhal.firmware_mocks import yarp_names
from ferhal.firmware_mocks.yarp_names import END, YarpNameServer

END_LINE = "*** end of message\r\n"


@pytest.fixture
def server():
    s = YarpNameServer("127.0.0.1", 0).start()
    try:
        yield s
    finally:
        s.close()


def test_end_marker_is_yarps() -> None:
    assert END == END_LINE


def test_register_lets_the_server_choose_the_port(server: YarpNameServer) -> None:
    first = server.port + 1
    assert server.answer("NAME_SERVER register /a tcp 127.0.0.1 ...") == (
        f"registration name /a ip 127.0.0.1 port {first} type tcp\r\n{END_LINE}"
    )
    assert server.answer("register /b ... ... -1", peer="127.0.0.9") == (  # YARP's tools send -1
        f"registration name /b ip 127.0.0.9 port {first + 1} type tcp\r\n{END_LINE}"
    )
    assert server.answer("register /c text 127.0.0.1 0") == (
        f"registration name /c ip 127.0.0.1 port {first + 2} type text\r\n{END_LINE}"
    )
    assert server.answer("register /d") == (
        f"registration name /d ip 127.0.0.1 port {first + 3} type tcp\r\n{END_LINE}"
    )
    assert server.answer("query /b") == f"registration name /b ip 127.0.0.9 port {first + 1} type tcp\r\n{END_LINE}"


def test_a_bad_port_is_refused_and_registers_nothing(server: YarpNameServer) -> None:
    assert server.answer("NAME_SERVER register /p tcp 127.0.0.1 many") == f"invalid port 'many'\r\n{END_LINE}"
    assert server.answer("NAME_SERVER query /p") == END_LINE  # unknown port: only the *** line


def test_list_and_unregister(server: YarpNameServer) -> None:
    server.answer("NAME_SERVER register /face/raw tcp 127.0.0.1 10003")
    assert server.answer("NAME_SERVER list") == (
        "registration name /face/raw ip 127.0.0.1 port 10003 type tcp\r\n"
        f"registration name /root ip 127.0.0.1 port {server.port} type tcp\r\n{END_LINE}"
    )
    assert server.answer("NAME_SERVER unregister /face/raw") == (
        f"registration name /face/raw ip none port none type none\r\n{END_LINE}"
    )
    assert server.answer("NAME_SERVER query /face/raw") == END_LINE


def test_unknown_commands_are_named(server: YarpNameServer) -> None:
    assert server.answer("NAME_SERVER bot query /p") == f"unknown command 'bot query /p'\r\n{END_LINE}"
    assert server.answer("register nameless") == f"unknown command 'register nameless'\r\n{END_LINE}"
    assert server.answer("x" * 200).startswith("unknown command '" + "x" * 80 + "'\r\n")


def test_the_registry_is_bounded(server: YarpNameServer, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(yarp_names, "MAX_PORTS", 2)
    server.answer("register /one tcp 127.0.0.1 20001")
    assert server.answer("register /two tcp 127.0.0.1 20002") == f"too many ports\r\n{END_LINE}"
    assert server.answer("register /one tcp 127.0.0.1 20003") == (  # re-registering a known name still works
        f"registration name /one ip 127.0.0.1 port 20003 type tcp\r\n{END_LINE}"
    )


def test_over_tcp_blank_lines_are_skipped() -> None:
    with (YarpNameServer("127.0.0.1", 0).start() as server,
          socket.create_connection(("127.0.0.1", server.port), timeout=10) as sock):
        sock.sendall(b"\r\n\nNAME_SERVER query /root\n")
        data = b""
        while END_LINE.encode() not in data:
            chunk = sock.recv(4096)
            assert chunk, "the name server closed before answering"
            data += chunk
    assert data.decode() == f"registration name /root ip 127.0.0.1 port {server.port} type tcp\r\n{END_LINE}"
    assert server.requests == ["query /root"]


def test_cli_port_out_of_range_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert yarp_names.main(["--port", "65536"]) == 2
    assert capsys.readouterr().err == "ferhal-mock yarp-server: --port 65536: must be 0..65535\n"


def test_cli_busy_port_is_a_one_line_error(server: YarpNameServer, capsys: pytest.CaptureFixture[str]) -> None:
    assert yarp_names.main(["--port", str(server.port)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"ferhal-mock yarp-server: cannot listen on 127.0.0.1:{server.port}: Address already in use")
    assert err.count("\n") == 1


def test_module_runs_as_a_script() -> None:
    proc = subprocess.run([sys.executable, "-m", "ferhal.firmware_mocks.yarp_names", "--port", "-1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr == "ferhal-mock yarp-server: --port -1: must be 0..65535\n"
