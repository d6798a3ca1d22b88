"""The bus client's broker socket: Nagle off, on the first connection and after every reconnect."""

from __future__ import annotations

import socket

import ferhal


def _nodelay(bus: ferhal.bus.Bus) -> int:
    sock = bus._client.socket()  # paho's live socket to the broker
    assert sock is not None
    return sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)


def test_nagle_is_off_on_connect_and_after_reconnect(broker, closing, wait_for) -> None:
    # With Nagle on, a small publish waits for the broker's delayed ACK whenever the previous one is
    # still unacknowledged: bench/broker.py saw expression latency tails of 15-40 ms from that alone.
    bus = closing(ferhal.connect(broker.url, reconnect_min=0.1, reconnect_max=0.5))
    assert _nodelay(bus)
    broker.kill()
    wait_for(lambda: not bus.connected, what="the client to notice the broker is gone")
    broker.start()  # same port
    wait_for(lambda: bus.connected, timeout=15, what="the client to reconnect")
    assert _nodelay(bus)
