"""Emotion tables from files: bad TOML names, keys and codes, unreadable files, duplicates, the ``**`` keep code."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from ferhal import ConfigError
from ferhal.drivers.icub_face_serial import EmotionTable, parse_emotions_ini
from ferhal.drivers.icub_face_serial.emotions import emotions_from_toml, load_emotions, load_emotions_toml


def _error(fn, *args) -> str:
    with pytest.raises(ConfigError) as info:
        fn(*args)
    return str(info.value)


def test_a_toml_table_with_keep_codes_loads_them_as_leave_unchanged(tmp_path: Path) -> None:
    f = tmp_path / "faces.toml"
    f.write_text('neu = { L = "02", R = "02", M = "08", S = "38" }\nta1 = { L = "**", R = "**", M = "08", S = "**" }\n')
    table = load_emotions(f)
    assert table.source == str(f) and list(table) == ["neu", "ta1"] and len(table) == 2
    assert table["ta1"] == {"L": None, "R": None, "M": 0x08, "S": None}
    assert table["neu"] == {"L": 0x02, "R": 0x02, "M": 0x08, "S": 0x38}
    assert repr(table) == f"EmotionTable(2 emotions from {f})"


def test_load_emotions_passes_a_table_through() -> None:
    table = EmotionTable({"hap": {"L": 2, "R": 2, "M": 0x0B, "S": 0x70}}, "mine")
    assert load_emotions(table) is table


@pytest.mark.parametrize(("data", "message"), [
    ({"bad-name": {}}, "x.toml: emotion name 'bad-name' must be letters, digits or '_'"),
    ({"neu": "02 02 08 38"}, "x.toml: emotion 'neu' must be a table of L, R, M, S codes"),
    ({"neu": {"L": "02", "R": "02", "M": "08"}},
     "x.toml: emotion 'neu' has keys ['L', 'M', 'R']: it must have exactly L, R, M, S"),
    ({"neu": {"L": "02", "R": "02", "M": "08", "S": "38", "X": "00"}},
     "x.toml: emotion 'neu' has keys ['L', 'M', 'R', 'S', 'X']: it must have exactly L, R, M, S"),
    ({"neu": {"L": "02", "R": "02", "M": "0b", "S": "38"}},
     "x.toml: emotion 'neu' part M: '0b' is not a code: expected two uppercase hex digits (00..FF)"),
])
def test_bad_toml_tables_name_the_emotion_and_what_is_wrong(data: dict, message: str) -> None:
    assert _error(emotions_from_toml, data, "x.toml") == message


def test_unreadable_and_invalid_toml_files(tmp_path: Path) -> None:
    missing = tmp_path / "none.toml"
    assert _error(load_emotions_toml, missing) == f"cannot read emotion table {missing}: No such file or directory"
    bad = tmp_path / "bad.toml"
    bad.write_text("neu = {")
    assert _error(load_emotions, bad).startswith(f"{bad}: not valid TOML: ")


def test_unreadable_and_non_text_ini_files(tmp_path: Path) -> None:
    missing = tmp_path / "emotions.ini"
    assert _error(load_emotions, missing) == f"cannot read emotions file {missing}: No such file or directory"
    binary = tmp_path / "binary.ini"
    binary.write_bytes(b"emotions 1\nE1 neu \xff\xfeh 02h 08h 38h\n")
    assert _error(load_emotions, binary).startswith(f"{binary}: not UTF-8/ASCII text: ")


def test_ini_errors_name_the_line() -> None:
    twice = "emotions 1\nemotions 1\nE1 neu 02h 02h 08h 38h\n"
    assert _error(parse_emotions_ini, twice, "f.ini") == \
        "f.ini line 2: 'emotions 1': 'emotions' is given twice (first on line 1)"
    bad_name = "emotions 1\nE1 ne-u 02h 02h 08h 38h\n"
    assert _error(parse_emotions_ini, bad_name, "f.ini") == \
        "f.ini line 2: 'E1 ne-u 02h 02h 08h 38h': emotion name 'ne-u' must be letters, digits or '_'"
    same_name = "emotions 2\nE1 neu 02h 02h 08h 38h\nE2 neu 02h 02h 08h 38h\n"
    assert _error(parse_emotions_ini, same_name, "f.ini") == \
        "f.ini line 3: 'E2 neu 02h 02h 08h 38h': emotion 'neu' is defined twice (first on line 2)"


def test_ini_entries_beyond_the_count_are_loaded_with_a_warning(caplog) -> None:
    caplog.set_level(logging.WARNING, logger="ferhal.drivers.icub_face_serial.emotions")
    table = parse_emotions_ini("emotions 1\nE1 neu 02h 02h 08h 38h\nE3 hap 02h 02h 0Bh **h\n", "f.ini")
    assert list(table) == ["neu", "hap"]
    assert table["hap"] == {"L": 2, "R": 2, "M": 0x0B, "S": None}
    assert [r.getMessage() for r in caplog.records] == ["f.ini: entries [3] lie beyond 'emotions 1'; loaded anyway"]
