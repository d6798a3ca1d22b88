"""Topic names and filters (spec 4.7): validation, matching, and the ACL 'covers' relation."""

from __future__ import annotations

import pytest

from ferhal.broker.codec import MalformedPacket
from ferhal.broker.topics import covers, filter_error, matches, validate_topic_name


@pytest.mark.parametrize(
    ("flt", "topic", "expected"),
    [
        ("a/b", "a/b", True),
        ("a/b", "a/c", False),
        ("a/+", "a/b", True),
        ("a/+", "a/b/c", False),
        ("a/+", "a/", True),  # an empty level is a level
        ("+/+", "/a", True),
        ("+", "/a", False),
        ("a/#", "a", True),  # '#' also matches the parent
        ("a/#", "a/b/c", True),
        ("a/#", "ab", False),
        ("#", "a/b", True),
        ("+/b/#", "x/b", True),
        ("sport/tennis/+", "sport/tennis/player1", True),
        ("sport/+/player1", "sport/tennis/player1", True),
        ("#", "$SYS/broker", False),  # '$' topics are not matched by leading wildcards
        ("+/broker", "$SYS/broker", False),
        ("$SYS/#", "$SYS/broker/uptime", True),
        ("$SYS/+/uptime", "$SYS/broker/uptime", True),
        ("a/+/c", "a//c", True),
        ("A/b", "a/b", False),  # case-sensitive
    ],
)
def test_matches(flt: str, topic: str, expected: bool) -> None:
    assert filter_error(flt) is None
    assert matches(flt, topic) is expected


@pytest.mark.parametrize("flt", ["", "a/#/b", "a#", "a/b#", "a+", "+a/b", "a/++", "a\x00"])
def test_invalid_filters(flt: str) -> None:
    assert filter_error(flt) is not None


@pytest.mark.parametrize("topic", ["", "a/+", "#", "a/#", "x\x00"])
def test_invalid_topic_names(topic: str) -> None:
    with pytest.raises(MalformedPacket):
        validate_topic_name(topic)


@pytest.mark.parametrize(
    ("pattern", "flt", "expected"),
    [
        ("a/#", "a/b", True),
        ("a/#", "a/+/c", True),
        ("a/#", "a/#", True),
        ("a/+", "a/#", False),
        ("a/+", "a/+", True),
        ("a/b", "a/+", False),
        ("#", "$SYS/#", False),
        ("$SYS/#", "$SYS/broker/+", True),
        ("a/+/c", "a/b/c", True),
        ("a/+/c", "a/b", False),
    ],
)
def test_covers(pattern: str, flt: str, expected: bool) -> None:
    assert covers(pattern, flt) is expected
