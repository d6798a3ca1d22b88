"""The Broker class in-process on the stock asyncio loop, and the daemon's loopback-only default."""

from __future__ import annotations

import asyncio
from pathlib import Path

from ferhal.broker import Broker, BrokerConfig, codec


async def _read(reader: asyncio.StreamReader, dec: codec.StreamDecoder, pending: list[codec.Packet]) -> codec.Packet:
    while not pending:
        data = await asyncio.wait_for(reader.read(65536), 10)
        assert data, "closed"
        pending += dec.feed(data)
    return pending.pop(0)


async def _scenario() -> tuple[list[codec.Packet], int]:
    broker = Broker(BrokerConfig(port=0, sys_interval=0))
    await broker.start()
    host, port = broker.addresses["mqtt"]
    try:
        reader, writer = await asyncio.open_connection(host, port)
        dec, pending = codec.StreamDecoder(), []
        writer.write(codec.encode(codec.Connect(client_id="inproc")))
        writer.write(codec.encode(codec.Subscribe(1, [("x/#", 1)])))
        writer.write(codec.encode(codec.Publish("x/y", b"hello", qos=1, packet_id=2)))
        got = [await _read(reader, dec, pending) for _ in range(4)]
        writer.close()
        return got, broker.stats.messages_received
    finally:
        await broker.stop()


def test_broker_in_process_on_stock_asyncio() -> None:
    got, received = asyncio.run(_scenario())
    assert got[0] == codec.Connack(0, False)
    assert got[1] == codec.Suback(1, [1])
    rest = sorted(got[2:], key=lambda p: type(p).__name__)
    assert rest[0] == codec.Puback(2)
    assert isinstance(rest[1], codec.Publish) and (rest[1].topic, rest[1].payload, rest[1].qos) == (
        "x/y",
        b"hello",
        1,
    )
    assert received == 1


def _listening_addresses(port: int) -> set[str]:
    out = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if int(p, 16) == port and state == "0A":
                out.add(addr)
    return out


def test_daemon_binds_loopback_by_default(ferhal_factory) -> None:
    b = ferhal_factory()
    assert _listening_addresses(b.port) == {"0100007F"}  # 127.0.0.1, little-endian hex


async def _persistent_sessions(n: int, limit: int) -> tuple[int, list[bool]]:
    broker = Broker(BrokerConfig(port=0, sys_interval=0, max_sessions=limit))
    await broker.start()
    host, port = broker.addresses["mqtt"]

    async def visit(cid: str, subscribe: bool) -> bool:
        reader, writer = await asyncio.open_connection(host, port)
        dec, pending = codec.StreamDecoder(), []
        writer.write(codec.encode(codec.Connect(client_id=cid, clean_session=False)))
        ack = await _read(reader, dec, pending)
        assert isinstance(ack, codec.Connack) and ack.return_code == 0, ack
        if subscribe:
            writer.write(codec.encode(codec.Subscribe(1, [(f"t/{cid}", 1)])))
            await _read(reader, dec, pending)
        writer.write(codec.encode(codec.Disconnect()))
        assert await asyncio.wait_for(reader.read(), 10) == b""  # the broker closed its side
        writer.close()
        return ack.session_present

    try:
        for i in range(n):  # every client id leaves a persistent session behind
            await visit(f"p{i}", subscribe=True)
        kept = len(broker.sessions)
        present = [await visit(f"p{i}", subscribe=False) for i in (n - 1, 0)]
        return kept, present
    finally:
        await broker.stop()


def test_offline_persistent_sessions_are_bounded_oldest_evicted() -> None:
    kept, (newest_present, oldest_present) = asyncio.run(_persistent_sessions(n=8, limit=3))
    assert kept == 3
    assert newest_present and not oldest_present


async def _subscribe_many(limit: int) -> list[codec.Packet]:
    broker = Broker(BrokerConfig(port=0, sys_interval=0, max_subscriptions=limit))
    await broker.start()
    host, port = broker.addresses["mqtt"]
    try:
        reader, writer = await asyncio.open_connection(host, port)
        dec, pending = codec.StreamDecoder(), []
        writer.write(codec.encode(codec.Connect(client_id="greedy")))
        writer.write(codec.encode(codec.Subscribe(1, [(f"t/{i}", 0) for i in range(5)])))
        writer.write(codec.encode(codec.Subscribe(2, [("t/0", 1), ("t/9", 0)])))  # a re-subscribe still works
        writer.write(codec.encode(codec.Unsubscribe(3, ["t/1"])))
        writer.write(codec.encode(codec.Subscribe(4, [("t/9", 0)])))  # room again after the unsubscribe
        got = [await _read(reader, dec, pending) for _ in range(5)]
        writer.close()
        return got
    finally:
        await broker.stop()


def test_subscriptions_per_client_are_bounded() -> None:
    # every distinct filter a client sent was kept: the session and the broker's index grew without bound
    connack, first, second, unsuback, third = asyncio.run(_subscribe_many(limit=3))
    assert connack == codec.Connack(0, False)
    assert first == codec.Suback(1, [0, 0, 0, codec.SUBACK_FAILURE, codec.SUBACK_FAILURE])
    assert second == codec.Suback(2, [1, codec.SUBACK_FAILURE])
    assert unsuback == codec.Unsuback(3)
    assert third == codec.Suback(4, [0])
