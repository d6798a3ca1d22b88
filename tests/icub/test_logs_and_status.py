"""What the iCub driver says: one INFO line per expression shown, one status (and one line) per change."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import ferhal
from ferhal.drive import run_driver_node
from ferhal.firmware_mocks.icub_face import IcubFaceMock
from ferhal.protocol import State, StatusMessage

DRIVER_LOG = "ferhal.drivers.icub_face_serial.driver"


def _shown_lines(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == DRIVER_LOG and r.levelno == logging.INFO]


def test_one_info_line_per_expression_shown_with_the_commands(mock: IcubFaceMock, open_icub, caplog) -> None:
    caplog.set_level(logging.INFO, logger="ferhal")
    drv = open_icub(port=mock.path)
    caplog.clear()
    drv.show("fear")  # docs/HARDWARE.md §2: fear is L04 R04 M66
    assert mock.wait_for(lambda m: len(m.commands) == 3)
    drv.show("fear")  # already shown: nothing sent, nothing said
    drv.show("disgust")  # L01 R01 M66: the mouth is already 66
    assert mock.wait_for(lambda m: len(m.commands) == 5)
    assert _shown_lines(caplog) == ["fear: L04 R04 M66", "disgust: L01 R01"]


def test_a_lost_board_is_one_status_change_however_many_retries(broker, mock: IcubFaceMock, open_icub,
                                                                  tmp_path: Path, closing, wait_for,
                                                                  caplog) -> None:
    caplog.set_level(logging.DEBUG, logger="ferhal")
    link = str(tmp_path / "ttyICUB")
    drv = open_icub(port=link, reconnect_initial=0.02, reconnect_maximum=0.05)
    statuses: list[StatusMessage] = []
    lock = threading.Lock()

    def on_status(_t: str, m: object) -> None:
        with lock:
            statuses.append(m)  # type: ignore[arg-type]

    closing(ferhal.connect(broker.url)).subscribe("ferhal/status/icub-count", on_status)
    bus = closing(ferhal.connect(broker.url, node="icub-count", heartbeat=0))
    stop = threading.Event()
    thread = threading.Thread(target=run_driver_node, args=(drv, bus, "ferhal/expressions/icub", stop),
                              kwargs={"poll": 0.02}, daemon=True)
    thread.start()
    try:
        wait_for(lambda: statuses and statuses[-1].state is State.ONLINE, what="online")
        mock.unplug()
        wait_for(lambda: drv.stats["reconnect_attempts"] >= 12, what="a dozen reconnect attempts")
        with lock:
            seen = [(m.state, m.detail) for m in statuses]
        assert [s for s, _ in seen] == [State.ONLINE, State.FAULT], seen
        detail = seen[1][1] or ""
        assert detail.startswith(f"serial port {link} lost (") and detail.endswith("; retrying every 0.05 s")
        status_lines = [r.getMessage() for r in caplog.records
                        if r.name == "ferhal.drive" and r.levelno >= logging.INFO]
        assert status_lines == [f"status online: {seen[0][1]}", f"status fault: {detail}"], status_lines
        mock.plug()
        wait_for(lambda: statuses[-1].state is State.ONLINE, what="online again")
        assert [m.state for m in statuses] == [State.ONLINE, State.FAULT, State.ONLINE]
    finally:
        stop.set()
        thread.join(timeout=10)
