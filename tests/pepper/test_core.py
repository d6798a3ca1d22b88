"""The pure core: palette files, config validation, and Expression -> the exact ALLeds calls."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ferhal import ConfigError, Expression, FerhalError
from ferhal.drivers.pepper_leds import LedCall, LedConfig, LedPlanner, Palette, plan_calls
from ferhal.drivers.pepper_leds.core import scale_colour

# docs/HARDWARE.md §3, the reference interface's palette
HARDWARE_PALETTE = {
    Expression.NEUTRAL: 0xFFFFFF,
    Expression.HAPPY: 0x00FF00,
    Expression.SAD: 0x0000FF,
    Expression.SURPRISE: 0xFF8000,
    Expression.FEAR: 0xFFFF00,
    Expression.DISGUST: 0xFF00FF,
    Expression.ANGER: 0xFF0000,
    Expression.CONTEMPT: 0x00FFFF,
}


def test_default_palette_is_hardware_md() -> None:
    assert dict(Palette.default()) == HARDWARE_PALETTE


@pytest.mark.parametrize("expression", list(Expression))
def test_each_category_gives_one_fade_per_default_group(expression: Expression) -> None:
    calls = LedPlanner(LedConfig()).plan(expression)
    colour = HARDWARE_PALETTE[expression]
    assert calls == [
        LedCall("fadeRGB", ("FaceLeds", colour, 0.5)),
        LedCall("fadeRGB", ("ChestLeds", colour, 0.5)),
    ]


def test_names_and_codes_are_accepted() -> None:
    cfg = LedConfig(groups=("AllLeds",), fade=0.25)
    assert plan_calls("surprise", cfg) == [LedCall("fadeRGB", ("AllLeds", 0xFF8000, 0.25))]
    assert plan_calls(6, cfg) == [LedCall("fadeRGB", ("AllLeds", 0xFF0000, 0.25))]
    with pytest.raises(FerhalError):
        plan_calls("bored", cfg)
    with pytest.raises(FerhalError):
        plan_calls(8, cfg)


def test_unchanged_colour_makes_no_call() -> None:
    planner = LedPlanner(LedConfig())
    assert len(planner.plan(Expression.HAPPY)) == 2
    assert planner.plan(Expression.HAPPY) == []
    assert planner.plan("happy") == []
    assert len(planner.plan(Expression.SAD)) == 2
    planner.forget()
    assert len(planner.plan(Expression.SAD)) == 2


def test_two_categories_of_one_colour_make_one_change() -> None:
    palette = Palette.from_mapping({"fear": 0x123456, "surprise": 0x123456})
    planner = LedPlanner(LedConfig(palette=palette))
    assert [c.args[1] for c in planner.plan("fear")] == [0x123456, 0x123456]
    assert planner.plan("surprise") == []
    assert plan_calls("surprise", planner.config, previous=0x123456) == []


def test_intensity_scales_channels() -> None:
    cfg = LedConfig(intensity=0.5)
    assert cfg.colour_for(Expression.SURPRISE) == 0x804000  # FF,80,00 halved, rounded
    assert cfg.colour_for(Expression.NEUTRAL) == 0x808080
    assert LedConfig(intensity=0.0).colour_for(Expression.NEUTRAL) == 0
    assert LedConfig(intensity=1.0).colour_for(Expression.SURPRISE) == 0xFF8000


@given(st.integers(0, 0xFFFFFF), st.floats(0.0, 1.0))
def test_scaled_channels_never_exceed_the_originals(colour: int, k: float) -> None:
    out = scale_colour(colour, k)
    for shift in (16, 8, 0):
        c, o = (colour >> shift) & 0xFF, (out >> shift) & 0xFF
        assert o <= c
        assert abs(o - c * k) <= 0.5 + 1e-9


def test_custom_groups() -> None:
    cfg = LedConfig(groups=["LeftFaceLeds", "RightFaceLeds", "LeftFaceLeds"])
    assert cfg.groups == ("LeftFaceLeds", "RightFaceLeds")
    assert [c.args[0] for c in LedPlanner(cfg).plan("happy")] == ["LeftFaceLeds", "RightFaceLeds"]


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"fade": -1}, "fade"),
        ({"fade": "slow"}, "fade"),
        ({"fade": float("nan")}, "fade"),
        ({"intensity": 1.5}, "intensity"),
        ({"intensity": -0.1}, "intensity"),
        ({"intensity": True}, "intensity"),
        ({"groups": []}, "groups"),
        ({"groups": ["FaceLeds", ""]}, "groups"),
        ({"groups": [3]}, "groups"),
    ],
)
def test_bad_config_is_a_config_error(kwargs: dict, words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        LedConfig(**kwargs)


def test_palette_file_overrides_some_categories(tmp_path) -> None:
    f = tmp_path / "p.toml"
    f.write_text('[palette]\nhappy = 0x112233\nSad = "#A0B0C0"\n')
    p = Palette.from_file(f)
    assert p[Expression.HAPPY] == 0x112233
    assert p[Expression.SAD] == 0xA0B0C0
    assert p[Expression.ANGER] == 0xFF0000  # untouched ones keep the default
    assert LedPlanner(LedConfig(palette=p)).plan("happy")[0].args[1] == 0x112233


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[palette]\nbored = 0x112233\n", "unknown category 'bored'"),
        ("[palette]\nhappy = 0x1000000\n", "out of range"),
        ("[palette]\nhappy = -1\n", "out of range"),
        ("[palette]\nhappy = 1.5\n", "type float"),
        ("[palette]\nhappy = true\n", "type bool"),
        ("[palette]\nhappy = [1, 2, 3]\n", "type list"),
        ('[palette]\nhappy = "green"\n', "#RRGGBB"),
        ('[palette]\nhappy = "#12345"\n', "#RRGGBB"),
        ("happy = 0x112233\n", "unknown top-level key"),
        ("[colours]\nhappy = 0x112233\n", "unknown top-level key"),
        ("palette = 3\n", "no \\[palette\\] table"),
        ("", "no \\[palette\\] table"),
        ("[palette\nhappy = 1\n", "not valid TOML"),
    ],
)
def test_bad_palette_file_is_a_config_error(tmp_path, text: str, words: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=words) as info:
        Palette.from_file(f)
    assert str(f) in str(info.value)


def test_missing_palette_file_is_a_config_error(tmp_path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        Palette.from_file(tmp_path / "nope.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe[palette]")
    with pytest.raises(ConfigError, match="UTF-8"):
        Palette.from_file(tmp_path / "bin.toml")
