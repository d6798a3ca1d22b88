"""The pure core: tables, raw-command validation, emotions.ini parsing, mapping overrides, planning."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ferhal import ConfigError, Expression, FerhalError
from ferhal.drivers.icub_face_serial import (
    Command,
    FacePlanner,
    default_emotions,
    default_mapping,
    load_emotions_ini,
    load_mapping,
    parse_command,
    parse_emotions_ini,
)
from ferhal.drivers.icub_face_serial.emotions import load_emotions

# docs/HARDWARE.md §2's emotion table, written out from the document
SPEC_TABLE = {
    "neu": ("02", "02", "08", "38"), "ta1": ("**", "**", "08", "**"), "ta2": ("**", "**", "16", "**"),
    "hap": ("02", "02", "0B", "70"), "sad": ("02", "02", "38", "38"), "sur": ("08", "08", "16", "38"),
    "ang": ("01", "01", "38", "70"), "evi": ("01", "01", "0B", "70"), "shy": ("04", "04", "38", "70"),
    "cun": ("04", "01", "38", "38"),
}


def test_bundled_emotion_table_is_hardware_md() -> None:
    table = default_emotions()
    assert list(table) == list(SPEC_TABLE)
    for name, codes in SPEC_TABLE.items():
        want = {p: None if c == "**" else int(c, 16) for p, c in zip("LRMS", codes, strict=True)}
        assert table[name] == want, name


def test_every_category_maps_to_the_hardware_md_commands(spec_faces: dict[str, list[str]]) -> None:
    planner = FacePlanner(default_mapping(), default_emotions())
    for expression in Expression:
        assert [c.text for c in planner.commands_for(expression)] == spec_faces[expression.name.lower()]
        assert b"".join(c.encode() for c in planner.commands_for(expression)) == "".join(
            spec_faces[expression.name.lower()]
        ).encode("ascii")


def test_only_changed_parts_are_planned() -> None:
    planner = FacePlanner(default_mapping(), default_emotions())
    first = planner.plan(Expression.HAPPY)
    for c in first:
        planner.mark_shown(c)
    assert [c.text for c in planner.plan(Expression.SAD)] == ["M38"]
    planner.mark_shown(Command("M", 0x38))
    assert planner.plan("sad") == []
    # Neutral leaves the eyelids as Happy set them, and the full face keeps S
    assert [c.text for c in planner.plan(0)] == ["M08"]
    assert [c.text for c in planner.full()] == ["L02", "R02", "M08", "S70"]
    planner.forget()
    assert [c.text for c in planner.plan("neutral")] == ["L02", "R02", "M08"]  # nothing known shown: all again


def test_eyelids_off_drops_every_s_command() -> None:
    planner = FacePlanner(default_mapping(), default_emotions(), eyelids=False)
    assert [c.text for c in planner.commands_for(Expression.HAPPY)] == ["L02", "R02", "M0B"]
    assert all(c.part != "S" for e in Expression for c in planner.commands_for(e))


@pytest.mark.parametrize("text", ["L04", "R00", "MFF", "S70", b"M0B"])
def test_valid_raw_commands(text: str | bytes) -> None:
    cmd = parse_command(text)
    assert cmd.encode() == (text if isinstance(text, bytes) else text.encode())


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("l04", "part letter must be one of L, R, M, S"),
        ("X04", "part letter must be one of L, R, M, S"),
        ("L0b", "two uppercase hex digits"),
        ("L0G", "two uppercase hex digits"),
        ("L4", "exactly 3"),
        ("L004", "exactly 3"),
        ("", "exactly 3"),
        (b"\xff04", "not ASCII"),
        (104, "not a string"),
    ],
)
def test_bad_raw_commands_are_clear_errors(text: object, says: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_command(text)  # type: ignore[arg-type]
    assert says in str(info.value)
    assert repr(text) in str(info.value)


def test_old_emotions_ini_is_read_as_is(old_ini: Path) -> None:
    table = load_emotions_ini(old_ini)
    assert len(table) == 10
    assert table["ang"] == {"L": 1, "R": 1, "M": 0x0B, "S": 0x50}
    assert table["evi"] == {"L": 1, "R": 1, "M": 0x38, "S": 0x50}
    assert table["ta1"] == {"L": None, "R": None, "M": 0x08, "S": None}
    planner = FacePlanner(default_mapping(), table)
    assert [c.text for c in planner.commands_for("anger")] == ["L01", "R01", "M0B"]
    assert [c.text for c in planner.commands_for("happy")] == ["L02", "R02", "M0B", "S50"]


def test_lowercase_hex_in_ini_is_normalised_to_uppercase_on_the_wire() -> None:
    table = parse_emotions_ini("emotions 1\nE1 hap 02h 02h 0bh 70H\n")
    assert table["hap"]["M"] == 0x0B


GOOD = "emotions 2\nE1 neu 02h 02h 08h 38h\nE2 hap 02h 02h 0Bh 70h\n"


@pytest.mark.parametrize(
    ("text", "line", "content", "rule"),
    [
        ("emotions 2\nE1 neu 02h 02h 08h\nE2 hap 02h 02h 0Bh 70h\n", 2, "E1 neu 02h 02h 08h", "6 fields"),
        ("emotions 2\nE1 neu 02h 02h 8h 38h\nE2 hap 02h 02h 0Bh 70h\n", 2, "E1 neu 02h 02h 8h 38h", "M code"),
        ("emotions 2\nE1 neu 02 02h 08h 38h\nE2 hap 02h 02h 0Bh 70h\n", 2, "E1 neu 02 02h 08h 38h", "L code"),
        ("emotions 2\nE1 neu 02h 02h 08h 38h\nE2 hap 02h 02h 0Bh 7Gh\n", 3, "E2 hap 02h", "S code"),
        ("emotions 2\nX1 neu 02h 02h 08h 38h\nE2 hap 02h 02h 0Bh 70h\n", 2, "X1 neu", "E<index>"),
        ("emotions two\nE1 neu 02h 02h 08h 38h\n", 1, "emotions two", "emotions N"),
        ("emotions 2\nE1 neu 02h 02h 08h 38h\nE2 neu 02h 02h 0Bh 70h\n", 3, "E2 neu", "defined twice"),
        ("emotions 2\nE1 neu 02h 02h 08h 38h\nE1 hap 02h 02h 0Bh 70h\n", 3, "E1 hap", "used twice"),
        ("emotions 3\nE1 neu 02h 02h 08h 38h\nE2 hap 02h 02h 0Bh 70h\n", 1, "E3", "missing"),
        ("emotions 2\nE1 neu 02h 02h 08h 38h\nhello world\n", 3, "hello world", "expected"),
    ],
)
def test_malformed_emotions_ini_names_line_and_content(
    tmp_path: Path, text: str, line: int, content: str, rule: str
) -> None:
    path = tmp_path / "emotions.ini"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_emotions_ini(path)
    message = str(info.value)
    assert f"line {line}" in message and content in message and rule in message, message
    assert str(path) in message


def test_emotions_ini_without_count_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no 'emotions N' line"):
        parse_emotions_ini("E1 neu 02h 02h 08h 38h\n")
    with pytest.raises(ConfigError, match="cannot read emotions file"):
        load_emotions_ini(tmp_path / "absent.ini")
    assert len(parse_emotions_ini(GOOD)) == 2


def test_unknown_names_are_clear_errors(tmp_path: Path) -> None:
    # a robot file without 'hap': the default mapping needs it
    only_neutral = parse_emotions_ini("emotions 1\nE1 neu 02h 02h 08h 38h\n", "robot.ini")
    with pytest.raises(ConfigError) as info:
        FacePlanner(default_mapping(), only_neutral)
    assert "'hap'" in str(info.value) and "robot.ini" in str(info.value) and "[happy]" in str(info.value)
    with pytest.raises(ConfigError, match="unknown emotion 'joy'"):
        default_emotions()["joy"]
    planner = FacePlanner(default_mapping(), default_emotions())
    with pytest.raises(FerhalError, match="unknown expression 'joy'"):
        planner.plan("joy")
    with pytest.raises(FerhalError, match="out of range"):
        planner.plan(8)


def test_mapping_override_replaces_only_named_categories(tmp_path: Path) -> None:
    path = tmp_path / "mapping.toml"
    path.write_text('[Fear]\nemotion = "shy"\nparts = "LRM"\n\n[neutral]\nemotion = "neu"\nraw = ["S50"]\n')
    planner = FacePlanner(load_mapping(path), default_emotions())
    assert [c.text for c in planner.commands_for("fear")] == ["L04", "R04", "M38"]
    assert [c.text for c in planner.commands_for("neutral")] == ["L02", "R02", "M08", "S50"]
    assert [c.text for c in planner.commands_for("contempt")] == ["L01", "R09", "ME9"]


@pytest.mark.parametrize(
    ("toml", "says"),
    [
        ("[fear\nraw = 1", "not valid TOML"),
        ('[joy]\nemotion = "hap"', "[joy] is not a category"),
        ('[fear]\nemotion = "shy"\ncolour = "red"', "unknown key(s) colour"),
        ('[fear]\nraw = ["L04", "Q04"]', "raw[1]"),
        ('[fear]\nraw = ["L04", "L05"]', "sets part L twice"),
        ('[fear]\nraw = "L04"', "must be a list"),
        ('[fear]\nemotion = "shy"\nparts = "LX"', "parts = 'LX'"),
        ('[fear]\nemotion = "shy"\nparts = "LL"', "distinct letters"),
        ('[fear]\nparts = "LRM"\nraw = ["L04"]', "without an emotion"),
        ("[fear]\n", "needs an 'emotion' or 'raw'"),
        ("fear = 3", "must be a table"),
        ("[fear]\nemotion = 3", "emotion = 3"),
    ],
)
def test_bad_mapping_toml_is_a_clear_error(tmp_path: Path, toml: str, says: str) -> None:
    path = tmp_path / "mapping.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError) as info:
        load_mapping(path)
    assert says in str(info.value) and str(path) in str(info.value), str(info.value)


def test_mapping_naming_an_emotion_the_table_lacks(tmp_path: Path) -> None:
    path = tmp_path / "mapping.toml"
    path.write_text('[fear]\nemotion = "scared"\n')
    with pytest.raises(ConfigError, match="emotion = 'scared' is not in"):
        FacePlanner(load_mapping(path), default_emotions())


def test_emotions_from_toml_file(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text('neu = { L = "02", R = "02", M = "08", S = "**" }\n')
    assert load_emotions(path)["neu"]["S"] is None
    path.write_text('neu = { L = "02", R = "02", M = "8" , S = "**" }\n')
    with pytest.raises(ConfigError, match="part M"):
        load_emotions(path)


@given(st.lists(st.sampled_from(list(Expression)), max_size=30), st.booleans())
def test_applying_only_the_planned_deltas_always_yields_the_wanted_face(sequence, eyelids) -> None:
    planner = FacePlanner(default_mapping(), default_emotions(), eyelids=eyelids)
    board: dict[str, int] = {}
    for expression in sequence:
        for command in planner.plan(expression):
            board[command.part] = command.code
            planner.mark_shown(command)
        full = {c.part: c.code for c in planner.commands_for(expression)}
        assert {p: board[p] for p in full} == full  # the expression's own parts are on the board
    assert board == planner.wanted
    assert eyelids or "S" not in board
