"""The Pepper core at its edges, with colours written from docs/HARDWARE.md §3 (never the bundled palette)."""

from __future__ import annotations

import pytest

from ferhal import ConfigError, Expression
from ferhal.drivers.pepper_leds.core import LedCall, LedConfig, LedPlanner, plan_calls, scale_colour

# docs/HARDWARE.md §3, the reference interface's palette, typed from the table
ORANGE, WHITE, GREEN, BLUE, RED = 0xFF8000, 0xFFFFFF, 0x00FF00, 0x0000FF, 0xFF0000


@pytest.mark.parametrize("fade", [float("inf"), float("-inf")])
def test_an_infinite_fade_is_a_config_error(fade: float) -> None:
    with pytest.raises(ConfigError, match=r"^fade: -?inf is out of range: it must be >= 0.0$"):
        LedConfig(fade=fade)


def test_a_zero_fade_is_allowed_and_sent() -> None:
    assert LedConfig(fade=0).calls_for_colour(RED) == [LedCall("fadeRGB", ("FaceLeds", RED, 0.0)),
                                                       LedCall("fadeRGB", ("ChestLeds", RED, 0.0))]


def test_intensity_bounds_are_inclusive() -> None:
    assert LedConfig(intensity=0).colour_for("happy") == 0
    assert LedConfig(intensity=1).colour_for("happy") == GREEN
    with pytest.raises(ConfigError, match=r"^intensity: 1.0001 is out of range: it must be 0.0..1.0$"):
        LedConfig(intensity=1.0001)


def test_a_single_string_is_one_group_not_its_letters() -> None:
    cfg = LedConfig(groups="AllLeds")  # type: ignore[arg-type]
    assert cfg.groups == ("AllLeds",)
    assert cfg.calls_for_colour(BLUE) == [LedCall("fadeRGB", ("AllLeds", BLUE, 0.5))]


def test_a_blank_group_name_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"^groups: '  ' is not a group name"):
        LedConfig(groups=["  "])
    with pytest.raises(ConfigError, match=r"^groups: the list is empty"):
        LedConfig(groups=())


@pytest.mark.parametrize(
    ("colour", "intensity", "want"),
    [
        (ORANGE, 0.5, 0x804000),   # 255 * 0.5 = 127.5 rounds up to 128; 128 * 0.5 = 64
        (0x010101, 0.5, 0x010101),  # 0.5 rounds up (Python's round() would give 0)
        (0x050505, 0.5, 0x030303),  # 2.5 rounds up (round() would give 2)
        (0x030303, 0.5, 0x020202),  # 1.5 rounds up
        (WHITE, 0.2, 0x333333),     # 51.0 exactly
        (0x0A0B0C, 0.25, 0x030303),  # 2.5, 2.75, 3.0 -> 3, 3, 3
        (WHITE, 0.0, 0x000000),
        (WHITE, 1.0, WHITE),
    ],
)
def test_scaling_rounds_half_up_per_channel(colour: int, intensity: float, want: int) -> None:
    assert scale_colour(colour, intensity) == want


def test_channels_do_not_leak_into_each_other() -> None:
    assert scale_colour(RED, 0.5) == 0x800000
    assert scale_colour(GREEN, 0.5) == 0x008000
    assert scale_colour(BLUE, 0.5) == 0x000080


def test_hardware_md_colours_reach_the_calls() -> None:
    planner = LedPlanner(LedConfig())
    want = {"neutral": WHITE, "happy": GREEN, "sad": BLUE, "surprise": ORANGE, "fear": 0xFFFF00,
            "disgust": 0xFF00FF, "anger": RED, "contempt": 0x00FFFF}
    for name, colour in want.items():
        assert planner.plan(name) == [LedCall("fadeRGB", ("FaceLeds", colour, 0.5)),
                                      LedCall("fadeRGB", ("ChestLeds", colour, 0.5))], name


def test_planner_sends_only_changes_and_forgets() -> None:
    planner = LedPlanner(LedConfig(groups=("FaceLeds",)))
    assert planner.plan(Expression.SAD) == [LedCall("fadeRGB", ("FaceLeds", BLUE, 0.5))]
    assert planner.plan(2) == []
    assert planner.plan("happy") == [LedCall("fadeRGB", ("FaceLeds", GREEN, 0.5))]
    planner.forget()
    assert planner.plan("happy") == [LedCall("fadeRGB", ("FaceLeds", GREEN, 0.5))]


def test_plan_calls_compares_with_the_colour_shown() -> None:
    cfg = LedConfig(groups=("ChestLeds",))
    assert plan_calls("anger", cfg, previous=RED) == []
    assert plan_calls("anger", cfg, previous=None) == [LedCall("fadeRGB", ("ChestLeds", RED, 0.5))]
    assert plan_calls("anger", cfg, previous=BLUE) == [LedCall("fadeRGB", ("ChestLeds", RED, 0.5))]


def test_a_non_palette_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"^palette: \{.*\} is not a Palette$"):
        LedConfig(palette={"happy": 1})  # type: ignore[arg-type]


def test_a_channel_never_spills_into_its_neighbour() -> None:
    # scale_colour is public: above 1.0 a full channel is clamped at 0xFF, never carried into the next one
    assert scale_colour(0x0000FF, 1.002) == 0x0000FF
    assert scale_colour(0x00FF00, 1.5) == 0x00FF00
    assert scale_colour(0xFFFFFF, 3.0) == 0xFFFFFF


def test_configs_and_calls_are_immutable_values() -> None:
    import dataclasses

    cfg = LedConfig(fade=0.25)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.fade = -1  # type: ignore[misc]  # would skip the range check done at construction
    call = LedCall("fadeRGB", ("FaceLeds", RED, 0.5))
    with pytest.raises(dataclasses.FrozenInstanceError):
        call.method = "reset"  # type: ignore[misc]
    assert len({call, LedCall("fadeRGB", ("FaceLeds", RED, 0.5))}) == 1  # hashable, equal by value
    assert len({cfg, LedConfig(fade=0.25)}) == 1
