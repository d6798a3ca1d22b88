"""The iCub planner at the edges the main core tests leave open: the ``**`` ("leave unchanged") parts of
emotions.ini (ta1, ta2 in docs/HARDWARE.md §2), deltas after a lost board, and the wire order."""

from __future__ import annotations

from pathlib import Path

import pytest

from ferhal import ConfigError, Expression
from ferhal.drivers.icub_face_serial import Command, FacePlanner, default_emotions, default_mapping, load_mapping
from ferhal.drivers.icub_face_serial.commands import order, parse_code


@pytest.fixture
def talking(tmp_path: Path):
    """A mapping whose Happy is 'ta1' and Sad is 'ta2' on every part: only their M code is set (docs/HARDWARE.md:
    ta1 = * * 08 *, ta2 = * * 16 *)."""
    f = tmp_path / "talk.toml"
    f.write_text('[happy]\nemotion = "ta1"\nparts = "LRMS"\n[sad]\nemotion = "ta2"\n')
    return load_mapping(f)


def test_star_parts_of_ta1_and_ta2_are_never_sent(talking) -> None:
    planner = FacePlanner(talking, default_emotions())
    assert [c.text for c in planner.commands_for("happy")] == ["M08"]
    assert [c.text for c in planner.commands_for("sad")] == ["M16"]
    # the rest of the bundled mapping is untouched: Anger is still ang on L, R, M (docs/HARDWARE.md)
    assert [c.text for c in planner.commands_for("anger")] == ["L01", "R01", "M38"]


def test_star_parts_leave_what_an_earlier_expression_set(talking) -> None:
    planner = FacePlanner(talking, default_emotions())
    for c in planner.plan("anger"):
        planner.mark_shown(c)
    assert [c.text for c in planner.plan("happy")] == ["M08"]  # ta1: eyebrows stay angry
    planner.mark_shown(Command("M", 0x08))
    assert [c.text for c in planner.full()] == ["L01", "R01", "M08"]
    assert [c.text for c in planner.plan("sad")] == ["M16"]


def test_after_forget_every_wanted_part_is_planned_again() -> None:
    planner = FacePlanner(default_mapping(), default_emotions())
    for c in planner.plan("happy"):
        planner.mark_shown(c)
    assert planner.plan("happy") == []
    planner.forget()  # the board was re-plugged: nothing is known to be shown
    assert [c.text for c in planner.plan("happy")] == ["L02", "R02", "M0B", "S70"]


def test_a_command_not_marked_shown_is_planned_again() -> None:
    planner = FacePlanner(default_mapping(), default_emotions())
    first = planner.plan("surprise")  # L08 R08 M16
    planner.mark_shown(first[0])  # only L08 reached the line
    assert [c.text for c in planner.plan("surprise")] == ["R08", "M16"]


def test_eyelids_false_keeps_eyebrows_and_mouth() -> None:
    planner = FacePlanner(default_mapping(), default_emotions(), eyelids=False)
    assert [c.text for c in planner.commands_for("happy")] == ["L02", "R02", "M0B"]
    assert [c.text for c in FacePlanner(default_mapping(), default_emotions()).commands_for("happy")] == [
        "L02", "R02", "M0B", "S70"]


def test_wire_order_is_l_r_m_s_whatever_the_dict_order() -> None:
    assert [c.text for c in order({"S": 0x70, "M": 0x0B, "R": 2, "L": 2})] == ["L02", "R02", "M0B", "S70"]
    assert [c.text for c in order({"M": 0x66})] == ["M66"]


@pytest.mark.parametrize(("text", "value"), [("00", 0), ("0B", 11), ("FF", 255), ("70", 0x70)])
def test_codes_read_as_hex(text: str, value: int) -> None:
    assert parse_code(text, field="f") == value


@pytest.mark.parametrize("text", ["0b", "G0", "0", "100", " 0B", 11])
def test_bad_codes_name_the_field(text: object) -> None:
    with pytest.raises(ConfigError, match=r"^where: .* is not a code: expected two uppercase hex digits \(00..FF\)$"):
        parse_code(text, field="where")  # type: ignore[arg-type]


def test_command_text_is_two_uppercase_hex_digits() -> None:
    assert Command("M", 0x0B).text == "M0B"
    assert Command("S", 0x7).encode() == b"S07"
    assert Command("L", 0xFF).encode() == b"LFF"


def test_a_mapping_naming_an_unknown_emotion_fails_at_construction(tmp_path: Path) -> None:
    f = tmp_path / "m.toml"
    f.write_text('[happy]\nemotion = "grin"\n')
    with pytest.raises(ConfigError, match=r"\[happy\] emotion = 'grin' is not in .*known emotions are neu, ta1"):
        FacePlanner(load_mapping(f), default_emotions())


def test_all_categories_in_order_have_a_face() -> None:
    planner = FacePlanner(default_mapping(), default_emotions())
    assert all(planner.commands_for(e) for e in Expression)


def test_face_codes_include_the_eyelids_unless_told() -> None:
    from ferhal.drivers.icub_face_serial import face_codes

    # docs/HARDWARE.md: Happy = hap on L, R, M, S = 02 02 0B 70
    assert face_codes(Expression.HAPPY, default_mapping(), default_emotions()) == {"L": 2, "R": 2, "M": 0x0B, "S": 0x70}
    assert face_codes(Expression.HAPPY, default_mapping(), default_emotions(), eyelids=False) == {
        "L": 2, "R": 2, "M": 0x0B}
