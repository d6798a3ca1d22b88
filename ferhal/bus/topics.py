"""Topic names of docs/PROTOCOL.md §4 and the MQTT topic/filter rules, checked before anything is sent."""

from __future__ import annotations

import re

from paho.mqtt.client import topic_matches_sub

from ferhal.errors import ConfigError

PREFIX = "ferhal"
_SOURCE = re.compile(r"[a-z0-9_.-]{1,32}")


def frames_topic(camera: str) -> str:
    """``ferhal/frames/<camera>``: frames, QoS 0, keep-latest."""
    return f"{PREFIX}/frames/{_segment('camera', camera)}"


def expressions_topic(name: str) -> str:
    """``ferhal/expressions/<name>``: expressions (``esr9`` for the model, ``icub``, ``pepper`` per robot)."""
    return f"{PREFIX}/expressions/{_segment('name', name)}"


def status_topic(node: str) -> str:
    """``ferhal/status/<node>``: a node's retained status; its MQTT will is its own offline status."""
    return f"{PREFIX}/status/{check_node(node)}"


def check_node(node: str) -> str:
    """A node name is a protocol ``source`` (it signs the node's status): 1..32 of ``[a-z0-9_.-]``."""
    if not isinstance(node, str) or not _SOURCE.fullmatch(node):
        raise ConfigError(f"node {node!r} is not a valid name: 1..32 characters of [a-z0-9_.-]")
    return node


def check_topic(topic: str) -> str:
    """A topic to publish on: non-empty UTF-8, no wildcards, no NUL, at most 65535 bytes."""
    if not isinstance(topic, str) or not topic:
        raise ConfigError(f"topic {topic!r} is empty: a topic needs at least one character")
    if "+" in topic or "#" in topic:
        raise ConfigError(f"topic {topic!r} contains a wildcard: publish needs a concrete topic")
    _check_text("topic", topic)
    return topic


def check_pattern(pattern: str) -> str:
    """A topic filter: ``+`` fills a whole level, ``#`` only as the whole last level (MQTT 3.1.1 §4.7)."""
    if not isinstance(pattern, str) or not pattern:
        raise ConfigError(f"topic filter {pattern!r} is empty: a filter needs at least one character")
    _check_text("topic filter", pattern)
    levels = pattern.split("/")
    for i, level in enumerate(levels):
        if "#" in level and (level != "#" or i != len(levels) - 1):
            raise ConfigError(f"topic filter {pattern!r}: '#' must be a whole level and the last one")
        if "+" in level and level != "+":
            raise ConfigError(f"topic filter {pattern!r}: '+' must fill a whole level")
    return pattern


def matches(pattern: str, topic: str) -> bool:
    """Whether ``topic`` matches the filter ``pattern`` (``$``-topics only match filters naming them)."""
    return bool(topic_matches_sub(pattern, topic))


def _segment(what: str, value: str) -> str:
    if not isinstance(value, str) or not value or "/" in value or "+" in value or "#" in value:
        raise ConfigError(f"{what} {value!r} must be one non-empty topic level without '/', '+' or '#'")
    return value


def _check_text(what: str, text: str) -> None:
    if "\x00" in text:
        raise ConfigError(f"{what} {text!r} contains NUL, which MQTT forbids")
    if len(text.encode("utf-8", "surrogatepass")) > 65535:
        raise ConfigError(f"{what} is {len(text.encode())} bytes long, MQTT allows at most 65535")
