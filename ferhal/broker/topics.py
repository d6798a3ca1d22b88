"""MQTT 3.1.1 topic names and filters: validation and matching (spec 4.7), pure functions."""

from __future__ import annotations

from ferhal.broker.codec import MalformedPacket


def validate_topic_name(topic: str) -> None:
    """Raise MalformedPacket unless ``topic`` is a valid PUBLISH topic name (no wildcards, not empty)."""
    if not topic:
        raise MalformedPacket("topic name: empty (spec MQTT-4.7.3-1)")
    if "+" in topic or "#" in topic:
        raise MalformedPacket(f"topic name: {topic[:64]!r} contains a wildcard (spec MQTT-3.3.2-2)")
    if "\x00" in topic:
        raise MalformedPacket("topic name: contains U+0000 (spec MQTT-1.5.3-2)")


def filter_error(topic_filter: str) -> str | None:
    """Return why ``topic_filter`` is invalid (spec 4.7.1), or None when it is valid."""
    if not topic_filter:
        return "empty (spec MQTT-4.7.3-1)"
    if "\x00" in topic_filter:
        return "contains U+0000"
    levels = topic_filter.split("/")
    for i, level in enumerate(levels):
        if "#" in level and (level != "#" or i != len(levels) - 1):
            return "'#' must be a whole level and the last one (spec MQTT-4.7.1-2)"
        if "+" in level and level != "+":
            return "'+' must occupy a whole level (spec MQTT-4.7.1-3)"
    return None


def is_valid_filter(topic_filter: str) -> bool:
    """True when ``topic_filter`` is a valid subscription filter."""
    return filter_error(topic_filter) is None


def has_wildcard(topic_filter: str) -> bool:
    """True when the filter contains '+' or '#'."""
    return "+" in topic_filter or "#" in topic_filter


def matches(topic_filter: str, topic: str) -> bool:
    """True when ``topic`` matches ``topic_filter``; '$' topics never match a leading wildcard (4.7.2)."""
    if topic_filter == topic:
        return True
    if topic.startswith("$") and topic_filter[:1] in ("+", "#"):
        return False
    f_levels = topic_filter.split("/")
    t_levels = topic.split("/")
    n = len(t_levels)
    for i, f in enumerate(f_levels):
        if f == "#":
            return True  # also matches the parent level: "a/#" matches "a"
        if i >= n:
            return False
        if f != "+" and f != t_levels[i]:
            return False
    return len(f_levels) == n


def covers(pattern: str, topic_filter: str) -> bool:
    """True when every topic that ``topic_filter`` matches is also matched by ``pattern`` (for ACLs)."""
    if topic_filter.startswith("$") != pattern.startswith("$") and pattern[:1] in ("+", "#"):
        return False
    p_levels = pattern.split("/")
    f_levels = topic_filter.split("/")
    for i, p in enumerate(p_levels):
        if p == "#":
            return True
        if i >= len(f_levels):
            return False
        f = f_levels[i]
        if f == "#":
            return False
        if p == "+":
            continue
        if f == "+" or f != p:
            return False
    return len(p_levels) == len(f_levels)
