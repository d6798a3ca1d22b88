"""Protocol messages over ISO-TP on python-can's virtual bus, classic CAN and CAN FD."""

from __future__ import annotations

import uuid

import can
import pytest

from ferhal import Expression
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, ProtocolError, encode
from ferhal.protocol.can import CanConfig, CanLink
from ferhal.protocol.testvectors import from_plain, load

VALID = [from_plain(v["message"]) for v in load("valid.json")]


@pytest.fixture()
def channel() -> str:
    return f"ferhal-test-{uuid.uuid4().hex[:8]}"


def _pair(channel: str, cfg: CanConfig) -> tuple[CanLink, CanLink]:
    return CanLink(cfg, channel=channel), CanLink(cfg.peer(), channel=channel)


def _jpeg_of_encoded_size(n: int) -> FrameMessage:
    """A frame message whose encoding is exactly n bytes."""
    base = FrameMessage(width=1, height=1, encoding=Encoding.JPEG, data=b"\x01", source="cam0", seq=1, stamp=2)
    size = n - (len(encode(base)) - 1)
    for _ in range(3):  # the bstr head grows with the length
        msg = base.replace(data=bytes(i % 251 + 1 for i in range(size)))
        size += n - len(encode(msg))
    assert len(encode(msg)) == n
    return msg


@pytest.mark.parametrize("fd", [False, True], ids=["classic", "fd"])
@pytest.mark.parametrize("extended", [False, True], ids=["11bit", "29bit"])
def test_every_valid_vector_crosses_the_bus(channel, fd, extended) -> None:
    cfg = CanConfig(rx_id=0x1ABCDE0 if extended else 0x321, tx_id=0x1ABCDE1 if extended else 0x123,
                    extended_id=extended, fd=fd)
    spy = can.Bus(interface="virtual", channel=channel)
    a, b = _pair(channel, cfg)
    try:
        for msg in VALID:
            a.send(msg)
            assert b.recv(timeout=5) == msg
            b.send(msg.replace(seq=(msg.seq + 1) % 2**32))
            assert a.recv(timeout=5) == msg.replace(seq=(msg.seq + 1) % 2**32)
        frames = []
        while (f := spy.recv(timeout=0)) is not None:
            frames.append(f)
    finally:
        a.close()
        b.close()
        spy.shutdown()
    ids = {f.arbitration_id for f in frames}
    assert ids == {cfg.rx_id, cfg.tx_id}
    assert all(f.is_extended_id == extended and f.is_fd == fd for f in frames)
    assert max(len(f.data) for f in frames) == (64 if fd else 8)
    assert a.dropped == b.dropped == 0


def test_classic_carries_up_to_4095_bytes_and_refuses_more(channel) -> None:
    a, b = _pair(channel, CanConfig())
    try:
        big = _jpeg_of_encoded_size(4095)
        a.send(big)
        assert b.recv(timeout=10) == big
        with pytest.raises(ProtocolError, match="4096 bytes"):
            a.send(_jpeg_of_encoded_size(4096), timeout=5)
        small = ExpressionMessage(category=Expression.FEAR, source="esr9", seq=3, stamp=4)
        a.send(small)  # the link is still usable after the refusal
        assert b.recv(timeout=5) == small
    finally:
        a.close()
        b.close()


def test_fd_carries_large_messages(channel) -> None:
    a, b = _pair(channel, CanConfig(fd=True))
    try:
        for n in (4096, 20000, 65535):
            msg = _jpeg_of_encoded_size(n)
            a.send(msg, timeout=20)
            assert b.recv(timeout=20) == msg
    finally:
        a.close()
        b.close()


def test_bad_payloads_are_counted_and_skipped(channel) -> None:
    a, b = _pair(channel, CanConfig(fd=True))
    good = ExpressionMessage(category=Expression.HAPPY, source="esr9", seq=1, stamp=2, confidence=0.875)
    try:
        a.send_bytes(b"\xa1\x00")  # a map, but no message
        a.send_bytes(encode(good) + b"\x00")  # trailing byte
        a.send(good)
        assert b.recv(timeout=5) == good
        assert b.errors["decode"] == 2 and b.dropped == 2
        # the bad payloads were skipped, not queued: the next message received is the next good one sent
        after = good.replace(seq=2)
        a.send(after)
        assert b.recv(timeout=5) == after
        assert b.dropped == 2
    finally:
        a.close()
        b.close()


def test_other_ids_are_not_received(channel) -> None:
    a, b = _pair(channel, CanConfig(rx_id=0x700, tx_id=0x701))
    stranger = CanLink(CanConfig(rx_id=0x710, tx_id=0x711), channel=channel)
    friend = CanLink(CanConfig(rx_id=0x711, tx_id=0x710), channel=channel)
    try:
        msg = ExpressionMessage(category=Expression.SAD, source="x", seq=0, stamp=0)
        a.send(msg)
        assert b.recv(timeout=5) == msg
        # a positive control: the stranger's first message is the one sent to its own id, not msg
        mine = ExpressionMessage(category=Expression.FEAR, source="y", seq=1, stamp=1)
        friend.send(mine)
        assert stranger.recv(timeout=5) == mine
    finally:
        for link in (a, b, stranger, friend):
            link.close()


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="11-bit"):
        CanConfig(rx_id=0x800)
    with pytest.raises(ValueError, match="different"):
        CanConfig(rx_id=0x10, tx_id=0x10)
    assert CanConfig(rx_id=0x800, tx_id=0x801, extended_id=True).peer().rx_id == 0x801
    with pytest.raises(ValueError, match="fd"):
        CanConfig(bitrate_switch=True)


def test_missing_isotp_names_the_extra(monkeypatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "isotp", None)  # what an environment without can-isotp looks like
    with pytest.raises(ImportError, match=r"ferhal\[can\]"):
        CanLink(CanConfig(), channel="unused")
