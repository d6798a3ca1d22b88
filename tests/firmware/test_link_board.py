"""ferhal-link --serial between the LED board (firmware in QEMU, or the mock) and a broker: the test
speaks only to the bus. Also: a QEMU restart (the board unplugged) is survived and the face restored."""

from __future__ import annotations

import time

import pytest

import ferhal
from ferhal import Expression
from ferhal.link import LinkBridge
from ferhal.protocol import ExpressionMessage, State, StatusMessage

MOSQUITTO = pytest.mark.parametrize("broker", ["mosquitto"], indirect=True)  # one broker kind is enough here


def expr(category: Expression, seq: int = 1) -> ExpressionMessage:
    return ExpressionMessage(seq=seq, stamp=seq, source="e2e", category=category)


@MOSQUITTO
def test_board_online_and_expressions_through_ferhal_link(board, broker, processes, closing, wait_for, tmp_path,
                                                          link_cmd) -> None:
    processes(link_cmd(board.url, "led1", broker.url), tmp_path / "link.log")
    bus = closing(ferhal.connect(broker.url, node="fw-test"))
    seen: list[StatusMessage] = []
    bus.subscribe("ferhal/status/led1", lambda _t, m: seen.append(m))
    wait_for(lambda: any(m.state is State.ONLINE and "showing off #000000" in (m.detail or "") for m in seen),
             what="the board's boot status on the bus")
    for seq, (category, words) in enumerate([(Expression.HAPPY, "showing happy #ffd700"),
                                             (Expression.ANGER, "showing anger #ff0000"),
                                             (Expression.SAD, "showing sad #1e90ff")], start=1):
        # published until seen: the link may subscribe a moment after the board's status came through
        wait_for(lambda c=category, s=seq, w=words: bus.publish("ferhal/expressions/led1", expr(c, s))
                 and any(w in (m.detail or "") for m in seen), what=words)
    assert seen[-1].state is State.ONLINE


@MOSQUITTO
def test_qemu_restart_is_survived_and_the_face_restored(qemu_board, broker, processes, closing, wait_for, tmp_path,
                                                        link_cmd) -> None:
    link = processes(link_cmd(qemu_board.url, "led1", broker.url), tmp_path / "link.log")
    bus = closing(ferhal.connect(broker.url, node="fw-restart"))
    seen: list[StatusMessage] = []
    bus.subscribe("ferhal/status/led1", lambda _t, m: seen.append(m))
    wait_for(lambda: any(m.state is State.ONLINE for m in seen), what="board online")
    wait_for(lambda: bus.publish("ferhal/expressions/led1", expr(Expression.SURPRISE))
             and any("showing surprise #ff8c00" in (m.detail or "") for m in seen), what="surprise shown")
    for attempt in range(2):  # unplug and plug back twice
        mark = len(seen)
        qemu_board.qemu.kill()
        wait_for(lambda m0=mark: any(m.state is State.OFFLINE for m in seen[m0:]), what="the link reporting it lost")
        time.sleep(0.3 * attempt)  # once at once, once after the link has backed off a little
        qemu_board.qemu.start()
        mark = len(seen)
        # the new board boots showing nothing; the link sends it the last face without a new publish
        wait_for(lambda m0=mark: any("showing off #000000" in (m.detail or "") for m in seen[m0:]),
                 what="the restarted board's boot status")
        wait_for(lambda m0=mark: any("showing surprise #ff8c00" in (m.detail or "") for m in seen[m0:]),
                 what="the face restored after the restart")
        assert link.poll() is None, (tmp_path / "link.log").read_text()[-2000:]
    wait_for(lambda: bus.publish("ferhal/expressions/led1", expr(Expression.HAPPY, 2))
             and any("showing happy #ffd700" in (m.detail or "") for m in seen), what="new expressions still work")


class _Device:
    where = "fake"
    dropped = 0

    def __init__(self) -> None:
        self.sent: list[object] = []

    def send(self, msg: object) -> None:
        self.sent.append(msg)

    def recv(self, timeout: float) -> list[object]:
        return []

    def close(self) -> None:
        pass


def test_bridge_sends_the_last_face_to_a_device_that_appears() -> None:
    bridge = LinkBridge("dev", lambda *_a: None)
    first = _Device()
    bridge.attach(first)
    assert first.sent == []  # nothing to restore yet
    bridge.deliver(expr(Expression.FEAR, 1))
    bridge.attach(None)
    assert bridge.deliver(expr(Expression.DISGUST, 2)) is False  # the device is away ...
    again = _Device()
    bridge.attach(again)  # ... and comes back: it gets the face it missed
    assert [m.category for m in again.sent] == [Expression.DISGUST]  # type: ignore[attr-defined]
    assert [m.category for m in first.sent] == [Expression.FEAR]  # type: ignore[attr-defined]
    # a board that was still booting missed that: its first status gets the face sent once more
    bridge.from_device(StatusMessage(state=State.ONLINE, source="dev", seq=0, stamp=0))
    bridge.from_device(StatusMessage(state=State.ONLINE, source="dev", seq=1, stamp=0))
    assert [m.category for m in again.sent] == [Expression.DISGUST] * 2  # type: ignore[attr-defined]
