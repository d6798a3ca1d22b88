"""Message construction at its edges, against docs/PROTOCOL.md's rules: what a robot shows (keys 19 and 24), the
detail text of a status (key 31), and integer-like and real-like values from other libraries (numpy)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from ferhal.protocol import Expression, ExpressionMessage, ProtocolError, State, StatusMessage
from ferhal.protocol.messages import check_real, check_uint


def _shown(**kw: object) -> ExpressionMessage:
    return ExpressionMessage(category=Expression.HAPPY, source="icub", seq=1, stamp=1, **kw)


def test_colours_from_a_mapping_are_held_sorted_by_group_and_read_back_as_a_dict() -> None:
    m = _shown(colours={"RightFaceLeds": 0xFFD700, "ChestLeds": 0x00FF00})
    assert m.colours == (("ChestLeds", 0x00FF00), ("RightFaceLeds", 0xFFD700))
    assert m.colour_map == {"ChestLeds": 0x00FF00, "RightFaceLeds": 0xFFD700}
    assert _shown().colour_map == {}  # absent: an empty dict, not None


@pytest.mark.parametrize(("colours", "words"), [
    ("ChestLeds", "key 24 (colours) = 'ChestLeds': must be a map of group name to colour"),
    (7, "key 24 (colours) = 7: must be a map of group name to colour"),
    ([("ChestLeds", 1, 2)], "key 24 (colours) item ('ChestLeds', 1, 2): must be a (group, colour) pair"),
    ([("ChestLeds", 1), ("ChestLeds", 2)], "key 24 (colours) names group 'ChestLeds' twice"),
    ({3: 0xFF0000}, "key 24 (colours) item 3: must be a text string"),
    ({"": 0xFF0000}, "key 24 (colours) item '' is 0 bytes: must be 1..32"),
    ({"ChestLeds": 0x1000000}, "key 24 (colours) = 16777216: must be in 0..16777215"),
    ({f"g{i}": 0 for i in range(17)}, "key 24 (colours) has 17 groups: must have 1..16"),
])
def test_bad_colours_are_refused_with_the_rule(colours: object, words: str) -> None:
    with pytest.raises(ProtocolError) as err:
        _shown(colours=colours)
    assert str(err.value) == words


@pytest.mark.parametrize(("commands", "words"), [
    ("L02", "key 19 (commands) = 'L02': must be an array of text strings"),
    ([b"L02"], "key 19 (commands) item b'L02': must be a text string"),
    (["\ud800"], "key 19 (commands) item '\\ud800': must be valid Unicode text"),
    (["x" * 65], "is 65 bytes: must be 1..64"),
    ([], "key 19 (commands) has 0 items: must have 1..16"),
])
def test_bad_commands_are_refused_with_the_rule(commands: object, words: str) -> None:
    with pytest.raises(ProtocolError) as err:
        _shown(commands=commands)
    assert words in str(err.value)


def test_a_status_detail_must_be_valid_unicode() -> None:
    with pytest.raises(ProtocolError, match=r"key 31 \(detail\) = '\\ud800': must be valid Unicode text"):
        StatusMessage(state=State.ONLINE, detail="\ud800", source="n", seq=1, stamp=1)


def test_integer_like_and_real_like_values_from_other_libraries() -> None:
    assert check_uint(3, "seq", np.uint16(7)) == 7 and type(check_uint(3, "seq", np.uint16(7))) is int
    with pytest.raises(ProtocolError, match=r"key 3 \(seq\) = 70000: must be in 0\.\.65535"):
        check_uint(3, "seq", np.int64(70000), 0, 65535)
    with pytest.raises(ProtocolError, match="must be an unsigned integer"):
        check_uint(3, "seq", np.float64(1.0))
    assert check_real(12, "confidence", Fraction(1, 2), 0.0, 1.0) == 0.5
    with pytest.raises(ProtocolError, match=r"key 12 \(confidence\) = Fraction\(3, 2\): must be in 0\.\.1$"):
        check_real(12, "confidence", Fraction(3, 2), 0.0, 1.0)
    with pytest.raises(ProtocolError, match="must be a real number"):
        check_real(12, "confidence", "0.5", 0.0, 1.0)
