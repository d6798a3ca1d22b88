"""Against a real YARP 3.5.0: ferhal.yarp and the icub-yarp driver with real peers, the mocks with real tools.

Peers: ``yarpserver``, ``yarp rpcserver`` (fed ``[ok]``), ``yarp read``, ``yarp rpc``, ``yarp write``,
``yarp connect``, ``yarp name query`` (docs/YARP.md, "A real YARP on these machines").
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable, Iterator

import pytest

import ferhal
from ferhal.firmware_mocks.icub_yarp import IcubYarpMock
from ferhal.firmware_mocks.yarp_names import YarpNameServer
from ferhal.protocol import State
from ferhal.yarp import Vocab, YarpError, connect, query, register, unregister

RealYarp = object  # the `real` fixture of conftest.py (a test module cannot import conftest)


def poll(condition: Callable[[], object], timeout: float = 10, what: str = "it") -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.02)


def messages(real: RealYarp, proc) -> list[str]:  # type: ignore[no-untyped-def]
    """What ``yarp rpcserver`` printed as received (``Message: set all hap``)."""
    return [ln[len("Message: "):] for ln in real.output(proc).splitlines() if ln.startswith("Message: ")]


def read_lines(real: RealYarp, proc) -> list[str]:  # type: ignore[no-untyped-def]
    """The bottles ``yarp read`` printed (its own log lines start with '[')."""
    return [ln for ln in real.output(proc).splitlines() if ln and not ln.startswith("[")]


@pytest.fixture
def rpcserver(real: RealYarp) -> Iterator:
    """``yarp rpcserver /icub/face/emotions/in`` with 50 ``[ok]`` replies queued on its stdin."""
    proc = real.tool("rpcserver", "/icub/face/emotions/in", stdin=True)
    assert proc.stdin is not None
    proc.stdin.write(b"[ok]\n" * 50)
    proc.stdin.flush()
    real.wait_registered("/icub/face/emotions/in")
    yield proc
    real.stop(proc)
    unregister(real.server, "/icub/face/emotions/in")


def test_name_server_protocol_with_yarpserver(real: RealYarp) -> None:
    root = query(real.server, "/root")
    assert root is not None and root.port == real.port
    assert query(real.server, "/nobody/here") is None
    made = register(real.server, "/ferhal/test", "127.0.0.1", 23456)
    assert (made.host, made.port, made.carrier) == ("127.0.0.1", 23456, "tcp")
    assert "port 23456" in real.run("name", "query", "/ferhal/test").stdout
    unregister(real.server, "/ferhal/test")
    assert query(real.server, "/ferhal/test") is None
    chosen = register(real.server, "/ferhal/auto")  # "..." lets yarpserver choose
    assert chosen.port > real.port
    unregister(real.server, "/ferhal/auto")


def test_client_rpc_to_rpcserver(real: RealYarp, rpcserver) -> None:  # type: ignore[no-untyped-def]
    with connect("/icub/face/emotions/in", real.address) as conn:
        assert conn.rpc(["set", "all", "hap"]) == [Vocab("ok")]
        assert conn.rpc(["set", "mou", "two words", 3, 2.5]) == [Vocab("ok")]
    poll(lambda: len(messages(real, rpcserver)) >= 2, what="rpcserver to print both messages")
    assert messages(real, rpcserver)[:2] == ["set all hap", 'set mou "two words" 3 2.5']


def test_client_write_to_yarp_read(real: RealYarp) -> None:
    reader = real.tool("read", "/ferhal/reader")
    real.wait_registered("/ferhal/reader")
    with connect("/ferhal/reader", real.address) as conn:
        for text in ("L02", "R02", "M0B", "S70"):
            conn.write([text])
        conn.write([1, -2, 0.5, "a b", [3, "x"], Vocab("ok")])
        with pytest.raises(YarpError, match="not an RPC port"):
            conn.rpc(["x"])
    poll(lambda: len(read_lines(real, reader)) >= 5, what="yarp read to print the bottles")
    assert read_lines(real, reader)[:5] == ["L02", "R02", "M0B", "S70", '1 -2 0.5 "a b" (3 x) [ok]']
    real.stop(reader)


def test_driver_emotions_against_rpcserver(real: RealYarp, rpcserver) -> None:  # type: ignore[no-untyped-def]
    d = ferhal.open_driver("icub-yarp", yarp_server=real.address)
    try:
        d.show("happy")
        d.show("sad")
        d.show("fear")
        assert d.status[0] == State.ONLINE
    finally:
        d.close()
    poll(lambda: len(messages(real, rpcserver)) >= 5, what="the driver's commands at rpcserver")
    assert messages(real, rpcserver) == ["set all hap", "set mou sad", "set raw L04", "set raw R04", "set raw M66"]


def test_driver_raw_mode_against_yarp_read(real: RealYarp) -> None:
    reader = real.tool("read", "/icub/face/raw/in")
    real.wait_registered("/icub/face/raw/in")
    d = ferhal.open_driver("icub-yarp", mode="raw", yarp_server=real.address)
    try:
        d.show("happy")
        d.show("sad")
    finally:
        d.close()
    poll(lambda: len(read_lines(real, reader)) >= 5, what="yarp read to print the raw commands")
    assert read_lines(real, reader) == ["L02", "R02", "M0B", "S70", "M38"]
    real.stop(reader)
    unregister(real.server, "/icub/face/raw/in")


def test_driver_restores_the_face_on_a_restarted_rpcserver(real: RealYarp) -> None:
    first = real.tool("rpcserver", "/icub/face/emotions/in", stdin=True)
    assert first.stdin is not None
    first.stdin.write(b"[ok]\n" * 10)
    first.stdin.flush()
    real.wait_registered("/icub/face/emotions/in")
    d = ferhal.open_driver("icub-yarp", yarp_server=real.address)
    try:
        d.show("anger")
        real.stop(first)
        poll(lambda: d.status[0] == State.FAULT, what="a fault after rpcserver stopped")
        second = real.tool("rpcserver", "/icub/face/emotions/in", stdin=True)
        assert second.stdin is not None
        second.stdin.write(b"[ok]\n" * 10)
        second.stdin.flush()
        poll(lambda: d.status[0] == State.ONLINE, 20, "online again on the new rpcserver")
        poll(lambda: len(messages(real, second)) >= 3, what="the restored face")
        assert messages(real, second) == ["set leb ang", "set reb ang", "set mou ang"]
    finally:
        d.close()
    real.stop(second)
    unregister(real.server, "/icub/face/emotions/in")


def test_mock_against_yarp_rpc_write_and_connect(real: RealYarp) -> None:
    face = IcubYarpMock(("127.0.0.1", real.port)).start()
    try:
        out = real.run("rpc", "/icub/face/emotions/in", input="set all sad\nget\nset mou hap\n")
        assert out.returncode == 0, out.stderr
        replies = [ln for ln in out.stdout.splitlines() if ln.startswith("Response")]
        assert replies == ["Response: [ok]", 'Response: [fail] "command not recognized"', "Response: [ok]"]
        assert face.face == {"L": 0x02, "R": 0x02, "M": 0x0B, "S": 0x38}
        out = real.run("write", "/ferhal/w1", "/icub/face/raw/in", input="L04\nM66\n")
        assert out.returncode == 0, out.stderr
        assert face.wait_for(lambda m: m.raw_strings("raw") == ["L04", "M66"])
        writer = real.tool("write", "/ferhal/w2", stdin=True)
        real.wait_registered("/ferhal/w2")
        assert real.run("connect", "/ferhal/w2", "/icub/face/raw/in").returncode == 0
        assert writer.stdin is not None
        writer.stdin.write(b"R08\n")
        writer.stdin.flush()
        assert face.wait_for(lambda m: m.face["R"] == 0x08)
        real.stop(writer)
        out = real.run("rpc", "/icub/face/emotions/in", input="quit\n")
        assert "[bye]" in out.stdout
        assert face.wait_for(lambda m: m.quitting.is_set())
    finally:
        face.close()


def test_mock_name_server_against_yarp_name_query(real: RealYarp, tmp_path) -> None:  # type: ignore[no-untyped-def]
    with YarpNameServer(port=0).start() as names:
        conf = tmp_path / "conf"
        conf.mkdir()
        (conf / "yarp.conf").write_text(f"127.0.0.1 {names.port} yarp\n")
        face = IcubYarpMock(("127.0.0.1", names.port)).start()
        try:
            env = dict(real.env, YARP_CONFIG_HOME=str(conf))

            out = subprocess.run([str(real.root / "bin" / "yarp"), "name", "query", "/icub/face/emotions/in"],
                                 env=env, capture_output=True, text=True, timeout=30)
            port = face.emotions_port.port if face.emotions_port else 0
            assert out.stdout.split("\n")[0] == \
                f"registration name /icub/face/emotions/in ip 127.0.0.1 port {port} type tcp"
            out = subprocess.run([str(real.root / "bin" / "yarp"), "rpc", "/icub/face/emotions/in"],
                                 env=env, input="set all hap\n", capture_output=True, text=True, timeout=30)
            assert "Response: [ok]" in out.stdout
            assert face.face == {"L": 0x02, "R": 0x02, "M": 0x0B, "S": 0x70}
        finally:
            face.close()


def test_bridge_with_yarp_read_and_yarp_write(real: RealYarp, broker, closing) -> None:  # type: ignore[no-untyped-def]
    from ferhal import Expression
    from ferhal.protocol import ExpressionMessage, now_us
    from ferhal.topology.yarp_forward import YarpForward

    reader = real.tool("read", "/consumer/in")
    real.wait_registered("/consumer/in")
    bus = closing(ferhal.connect(broker.url, node="bridge-real"))
    out = YarpForward(bus, direction="to-yarp", topic="ferhal/expressions/esr9", port="/consumer/in",
                      yarp_server=real.address).start()
    back = YarpForward(bus, direction="from-yarp", topic="ferhal/expressions/yarp", port="/ferhal/expressions:i",
                       yarp_server=real.address).start()
    try:
        got: list = []
        bus.subscribe("ferhal/expressions/yarp", lambda _t, m: got.append(m))
        scores = (0.0, 0.75, 0.0, 0.25, 0.0, 0.0, 0.0, 0.0)
        deadline = time.monotonic() + 20
        seq = 0
        while not read_lines(real, reader) and time.monotonic() < deadline:
            bus.publish("ferhal/expressions/esr9", ExpressionMessage(category=Expression.HAPPY, confidence=0.75,
                                                                     scores=scores, source="esr9", seq=seq,
                                                                     stamp=now_us()))
            seq += 1
            time.sleep(0.1)
        assert read_lines(real, reader)[0] == "hap 0.75 (0.0 0.75 0.0 0.25 0.0 0.0 0.0 0.0)"
        w = real.run("write", "/ferhal/w3", "/ferhal/expressions:i",
                     input="sad 0.5 (0.0 0.0 0.5 0.5 0.0 0.0 0.0 0.0)\n")
        assert w.returncode == 0, w.stderr
        poll(lambda: got, what="the bottle from yarp write on the bus")
        assert (got[0].category, got[0].confidence, got[0].scores) == \
            (Expression.SAD, 0.5, (0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0))
    finally:
        out.stop()
        back.stop()
        real.stop(reader)
