"""The bus: protocol v1 messages over MQTT 3.1.1 (paho), by broker URL (``ferhal.connect``)."""

from __future__ import annotations

from .client import Bus, BusError, BusStats, Handler, Subscription, connect
from .queues import Latest, MessageStream
from .topics import (
    check_node,
    check_pattern,
    check_topic,
    expressions_topic,
    frames_topic,
    matches,
    status_topic,
)
from .url import DEFAULT_URL, BrokerURL, parse_url

__all__ = [
    "DEFAULT_URL",
    "BrokerURL",
    "Bus",
    "BusError",
    "BusStats",
    "Handler",
    "Latest",
    "MessageStream",
    "Subscription",
    "check_node",
    "check_pattern",
    "check_topic",
    "connect",
    "expressions_topic",
    "frames_topic",
    "matches",
    "parse_url",
    "status_topic",
]
