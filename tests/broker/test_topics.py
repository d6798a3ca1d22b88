"""Topic names and filters (spec 4.7): validation, matching, and the ACL 'covers' relation."""

from __future__ import annotations

import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ferhal.broker.codec import MalformedPacket
from ferhal.broker.topics import covers, filter_error, has_wildcard, is_valid_filter, matches, validate_topic_name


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
        # '$' topics (spec 4.7.2): a leading wildcard never reaches them, in an ACL as in matching
        ("+/broker", "$SYS/broker", False),
        ("#", "$SYS/x", False),
        ("+/#", "$SYS/x", False),
        ("$SYS/#", "$SYS/broker/x", True),
        ("$SYS/+", "$SYS/broker", True),
        ("#", "a/b", True),  # positive controls: the '$' rule must not refuse ordinary filters
        ("+/broker", "x/broker", True),
        ("+", "a", True),
        ("a/b", "a/c", False),  # a literal level must equal the filter's
        ("a/b", "a/b", True),
        ("a/b", "a/b/c", False),
        ("a/b/c", "a/b", False),
        ("a/+", "a/b/#", False),  # '#' in the filter reaches below what '+' covers
        ("a/#", "a", True),  # 'a/#' matches the parent 'a' (spec 4.7.1.2)
    ],
)
def test_covers(pattern: str, flt: str, expected: bool) -> None:
    assert covers(pattern, flt) is expected


@pytest.mark.parametrize(
    ("flt", "valid", "wildcard"),
    [
        ("a/b", True, False),
        ("a/+", True, True),
        ("a/#", True, True),
        ("#", True, True),
        ("+", True, True),
        ("a/#/b", False, True),
        ("a+", False, True),
        ("", False, False),
        ("$SYS/broker", True, False),
    ],
)
def test_is_valid_filter_and_has_wildcard(flt: str, valid: bool, wildcard: bool) -> None:
    """Spec 4.7.1: '+' and '#' are the only wildcards; each must fill a whole level ('#' the last one)."""
    assert is_valid_filter(flt) is valid
    assert has_wildcard(flt) is wildcard


_level = st.sampled_from(["a", "b", "", "$x", "sport"])


def _oracle(flt: str, topic: str) -> bool:
    """Spec 4.7 as a regular expression, independent of the implementation under test."""
    if topic.startswith("$") and flt[:1] in ("+", "#"):
        return False
    parts = []
    for i, level in enumerate(flt.split("/")):
        if level == "#":
            # 'a/#' matches 'a' and 'a/...'; '#' alone matches everything
            return re.fullmatch("/".join(parts) + ("(/.*)?" if parts else ".*"), topic) is not None
        parts.append("[^/]*" if level == "+" else re.escape(level))
        del i
    return re.fullmatch("/".join(parts), topic) is not None


@settings(max_examples=2000, deadline=None)
@given(
    st.lists(st.one_of(_level, st.just("+")), min_size=1, max_size=4).map("/".join).filter(bool)
    | st.lists(st.one_of(_level, st.just("+")), max_size=3).map(lambda ls: "/".join([*ls, "#"])).filter(bool),
    st.lists(_level, min_size=1, max_size=5).map("/".join).filter(bool),
)
def test_matches_agrees_with_a_regex_oracle(flt: str, topic: str) -> None:
    assert filter_error(flt) is None
    assert matches(flt, topic) is _oracle(flt, topic)
