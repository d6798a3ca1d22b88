"""The icub-yarp driver against the YARP face mock and its name server (no YARP installed needed).

Oracles: docs/HARDWARE.md §2 (category -> face, the emotion table) and docs/YARP.md (emotionInterface's
commands and replies).
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

import ferhal
from ferhal import Expression
from ferhal.drivers.icub_yarp import IcubYarpDriver
from ferhal.errors import ConfigError, DriverError
from ferhal.firmware_mocks.icub_yarp import IcubYarpMock
from ferhal.firmware_mocks.yarp_names import YarpNameServer
from ferhal.protocol import ExpressionMessage, State, StatusMessage, now_us

HAPPY = {"L": 0x02, "R": 0x02, "M": 0x0B, "S": 0x70}
SAD_ON_HAPPY = {"L": 0x02, "R": 0x02, "M": 0x38, "S": 0x70}
FEAR_ON_HAPPY = {"L": 0x04, "R": 0x04, "M": 0x66, "S": 0x70}


def open_driver(server: str, closing: Callable, **kw: object) -> IcubYarpDriver:
    return closing(ferhal.open_driver("icub-yarp", yarp_server=server, **kw))  # type: ignore[no-any-return]


def test_happy_is_set_all_hap(face: IcubYarpMock, server: str, closing: Callable) -> None:
    d = open_driver(server, closing)
    d.show(Expression.HAPPY)
    assert face.rpc_log == ["set all hap"]
    assert face.face == HAPPY
    assert d.status[0] == State.ONLINE


def test_each_category_per_part_and_only_what_changed(face: IcubYarpMock, server: str, closing: Callable) -> None:
    d = open_driver(server, closing)
    d.show("neutral")  # neu on L, R, M; eyelids untouched
    assert face.rpc_log == ["set leb neu", "set reb neu", "set mou neu"]
    d.show("happy")  # L and R already 02: hap changes the mouth and the eyelids only
    assert face.rpc_log[3:] == ["set mou hap", "set eli hap"]
    d.show("happy")
    assert len(face.rpc_log) == 5  # nothing changed, nothing sent
    d.show("sad")
    assert face.rpc_log[5:] == ["set mou sad"]
    assert face.face == SAD_ON_HAPPY
    d.show("fear")  # raw codes L04 R04 M66
    assert face.rpc_log[6:] == ["set raw L04", "set raw R04", "set raw M66"]
    assert face.face == FEAR_ON_HAPPY
    for e in Expression:
        d.show(e)
    d.close()
    assert not any(c.split()[0] in ("quit", "exit", "bye") for c in face.rpc_log)
    assert not face.quitting.is_set()
    # emotionInterface is still there after the driver closed
    assert face.emotions_port is not None and face.emotions_port.listener is not None


def test_commands_raw_uses_ferhal_codes(face: IcubYarpMock, server: str, closing: Callable) -> None:
    d = open_driver(server, closing, commands="raw")
    d.show("happy")
    assert face.rpc_log == ["set raw L02", "set raw R02", "set raw M0B", "set raw S70"]
    assert face.face == HAPPY


def test_no_eyelids(face: IcubYarpMock, server: str, closing: Callable) -> None:
    d = open_driver(server, closing, eyelids=False)
    d.show("happy")
    assert face.rpc_log == ["set leb hap", "set reb hap", "set mou hap"]


def test_fail_reply_is_a_fault(face: IcubYarpMock, server: str, closing: Callable, tmp_path: Path) -> None:
    mapping = tmp_path / "m.toml"
    mapping.write_text('[happy]\nemotion = "xyz"\nparts = "LRM"\n')
    d = open_driver(server, closing, mapping=str(mapping))
    d.show("happy")
    assert face.rpc_log[0] == "set leb xyz"
    state, detail = d.status
    assert state == State.FAULT
    assert "[fail]" in detail and "set leb xyz" in detail
    d.show("sad")  # a later command that works brings it back online
    assert d.status[0] == State.ONLINE


def test_set_all_unknown_is_warned(face: IcubYarpMock, server: str, closing: Callable, tmp_path: Path,
                                   caplog: pytest.LogCaptureFixture) -> None:
    mapping = tmp_path / "m.toml"
    mapping.write_text('[happy]\nemotion = "xyz"\n')
    with caplog.at_level(logging.WARNING, logger="ferhal.drivers.icub_yarp"):
        d = open_driver(server, closing, mapping=str(mapping))
        d.show("happy")
    assert face.rpc_log == ["set all xyz"]
    assert d.status[0] == State.ONLINE  # emotionInterface said [ok] ...
    assert face.face == {"L": None, "R": None, "M": None, "S": None}  # ... and showed nothing
    warned = [r.getMessage() for r in caplog.records if "xyz" in r.getMessage()]
    assert warned and any("set all" in w and "[ok]" in w for w in warned)


def test_raw_mode_streams_one_string_bottles(face: IcubYarpMock, server: str, closing: Callable) -> None:
    d = open_driver(server, closing, mode="raw")
    assert d.port == "/icub/face/raw/in"
    d.show("happy")
    assert face.wait_for(lambda m: len(m.raw_strings("raw")) == 4)
    assert face.raw_strings("raw") == ["L02", "R02", "M0B", "S70"]
    d.show("sad")
    assert face.wait_for(lambda m: len(m.raw_strings("raw")) == 5)
    assert face.raw_strings("raw")[4:] == ["M38"]
    assert face.rpc_log == []


def test_simulator_port_names(names: YarpNameServer, server: str, closing: Callable) -> None:
    sim = closing(IcubYarpMock(("127.0.0.1", names.port), prefix="/icubSim/face").start())
    d = open_driver(server, closing, port="/icubSim/face/emotions/in")
    d.show("anger")
    assert sim.rpc_log == ["set leb ang", "set reb ang", "set mou ang"]


def test_server_from_yarp_conf(face: IcubYarpMock, names: YarpNameServer, tmp_path: Path, closing: Callable,
                               monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "yarp.conf").write_text(f"127.0.0.1 {names.port} yarp\n")
    monkeypatch.setenv("YARP_CONFIG_HOME", str(tmp_path))
    d = closing(ferhal.open_driver("icub-yarp"))
    d.show("happy")
    assert face.rpc_log == ["set all hap"]


def test_open_errors_are_one_line(server: str, dead_port: Callable[[], int]) -> None:
    with pytest.raises(DriverError, match="/icub/face/emotions/in is not registered"):
        ferhal.open_driver("icub-yarp", yarp_server=server)
    with pytest.raises(DriverError, match="unreachable"):
        ferhal.open_driver("icub-yarp", yarp_server=f"127.0.0.1:{dead_port()}")
    with pytest.raises(ConfigError, match="mode"):
        ferhal.open_driver("icub-yarp", yarp_server=server, mode="serial")
    with pytest.raises(ConfigError, match="YARP port name"):
        ferhal.open_driver("icub-yarp", yarp_server=server, port="/dev/ttyACM0 x")


def test_restarted_module_gets_the_face_back(face: IcubYarpMock, server: str, closing: Callable) -> None:
    d = open_driver(server, closing)
    d.show("happy")
    d.show("sad")
    face.vanish()  # emotionInterface dies: unregistered, connections closed
    deadline = time.monotonic() + 10
    while d.status[0] != State.FAULT and time.monotonic() < deadline:
        time.sleep(0.02)
    assert d.status[0] == State.FAULT and "lost" in d.status[1]
    d.show("anger")  # remembered while the port is away
    face.face.update({"L": None, "R": None, "M": None, "S": None})
    face.rpc_log.clear()
    face.restart()  # back on another TCP port
    assert face.wait_for(lambda m: m.face == {"L": 0x01, "R": 0x01, "M": 0x38, "S": 0x70}, 20), face.rpc_log
    # the whole wanted face: anger on L, R, M (docs/HARDWARE.md §2) and the eyelids happy left
    assert face.rpc_log == ["set leb ang", "set reb ang", "set mou ang", "set eli hap"]
    deadline = time.monotonic() + 10
    while d.status[0] != State.ONLINE and time.monotonic() < deadline:
        time.sleep(0.02)
    assert d.status[0] == State.ONLINE


def test_ferhal_drive_icub_yarp(broker, face: IcubYarpMock, server: str, tmp_path: Path, closing: Callable,
                                wait_for: Callable) -> None:
    log = open(tmp_path / "drive.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "ferhal.drive", "icub-yarp", "--port", "/icub/face/emotions/in",
         "--yarp-server", server, "--broker", broker.url],
        stdout=log, stderr=subprocess.STDOUT,
    )
    log.close()
    try:
        bus = closing(ferhal.connect(broker.url, node="yarp-test"))
        statuses: list[StatusMessage] = []
        lock = threading.Lock()

        def on_status(_topic: str, message: object) -> None:
            if isinstance(message, StatusMessage):
                with lock:
                    statuses.append(message)

        bus.subscribe("ferhal/status/icub-yarp-driver", on_status)
        wait_for(lambda: statuses and statuses[-1].state == State.ONLINE, 20, "the node's online status")
        deadline = time.monotonic() + 20
        seq = 0
        while time.monotonic() < deadline and face.face != HAPPY:
            bus.publish("ferhal/expressions/icub",
                        ExpressionMessage(category=Expression.HAPPY, source="esr9", seq=seq, stamp=now_us()))
            seq += 1
            face.wait_for(lambda m: m.face == HAPPY, timeout=0.3)
        assert face.face == HAPPY
        assert face.rpc_log[0] == "set all hap"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
    assert proc.returncode == 0, (tmp_path / "drive.log").read_text()
    assert not face.quitting.is_set()


def test_ferhal_drive_help_and_option_checks() -> None:
    out = subprocess.run([sys.executable, "-m", "ferhal.drive", "icub-yarp", "--help"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0
    for flag in ("--port NAME", "--yarp-server HOST:PORT", "--mode emotions|raw", "--commands names|raw"):
        assert flag in out.stdout
    assert "--allow-port-scheme" not in out.stdout  # a YARP port name is not a serial URL (DECISIONS)
    plugin = ferhal.drivers.load_plugin("icub-yarp")
    assert plugin.check_options({"port": "/icub/face/emotions/in"})["port"] == "/icub/face/emotions/in"
    with pytest.raises(ConfigError, match="no option 'baud'"):
        plugin.check_options({"baud": 9600})


def test_name_server_down_then_back(names: YarpNameServer, face: IcubYarpMock, server: str,
                                    closing: Callable) -> None:
    d = open_driver(server, closing)
    d.show("happy")
    port = names.port
    names.close()  # the name server goes away, and so does emotionInterface
    face.vanish(unregister=False)
    deadline = time.monotonic() + 10
    while "reconnect failed" not in d.status[1] and time.monotonic() < deadline:
        time.sleep(0.02)
    state, detail = d.status
    assert state == State.FAULT and "unreachable" in detail
    d.show("anger")
    again = closing(YarpNameServer(port=port).start())  # back on the same address
    face.face.update({"L": None, "R": None, "M": None, "S": None})
    face.restart()
    assert face.wait_for(lambda m: m.face == {"L": 0x01, "R": 0x01, "M": 0x38, "S": 0x70}, 20), face.rpc_log
    assert "query /icub/face/emotions/in" in again.requests
