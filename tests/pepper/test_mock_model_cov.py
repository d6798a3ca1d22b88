"""The ALLeds mock's LED model on its own (pure, explicit times): names, fades, errors as NAOqi words them.

The libqi-hosted service runs the model on libqi's own threads, which coverage does not trace; these tests
pin the model's behaviour in the test thread, with colours and group sizes from docs/HARDWARE.md §3.
"""

from __future__ import annotations

import math

import pytest

from ferhal.firmware_mocks.naoqi_leds_model import ALLedsError, Layout, LedModel

EYE_RED = "Face/Led/Red/Left/0Deg/Actuator/Value"
EAR = "Ears/Led/Left/0Deg/Actuator/Value"


@pytest.fixture
def model() -> LedModel:
    return LedModel()


def test_layout_sizes_match_hardware_md() -> None:
    lay = Layout.pepper()
    assert len(lay.resolve("LeftFaceLeds")) == 8 * 3  # 8 RGB LEDs per eye
    assert len(lay.resolve("EarLeds")) == 2 * 10  # 10 blue-only LEDs per ear
    assert len(lay.resolve("ChestLeds")) == 3
    assert len(lay.resolve("AllLeds")) == 2 * 8 * 3 + 3 + 20
    assert lay.resolve(EYE_RED) == (EYE_RED,)  # an actuator name covers itself
    with pytest.raises(KeyError):
        lay.resolve("NoseLeds")


def test_names_are_checked_with_naoqi_style_errors(model: LedModel) -> None:
    with pytest.raises(ALLedsError, match=r"^ALLeds::fade: the name must be a string, got 3$"):
        model.actuators_of("fade", 3)
    with pytest.raises(ALLedsError, match=r"ALLeds::reset: 'NoseLeds' is neither a group nor an LED"):
        model.reset("NoseLeds", 0.0)
    assert model.actuators_of("query", EAR) == (EAR,)


def test_colour_names_are_the_seven_of_hardware_md(model: LedModel) -> None:
    expected = {"white": 0xFFFFFF, "red": 0xFF0000, "green": 0x00FF00, "blue": 0x0000FF,
                "yellow": 0xFFFF00, "magenta": 0xFF00FF, "cyan": 0x00FFFF}
    assert {n: model.colour_by_name("fadeRGB", n) for n in expected} == expected
    with pytest.raises(ALLedsError) as err:
        model.colour_by_name("fadeRGB", "orange")
    assert str(err.value) == (
        "ALLeds::fadeRGB: unknown colour name 'orange': expected white, red, green, blue, yellow, magenta, cyan"
    )


def test_reset_of_one_group_leaves_the_others(model: LedModel) -> None:
    model.fade_rgb("AllLeds", 0x000000, 0.0, 1.0)
    model.reset("LeftFaceLeds", 2.0)
    assert model.colour("LeftFaceLeds", 2.0) == 0xFFFFFF
    assert model.colour("RightFaceLeds", 2.0) == 0x000000
    assert model.colour("EarLeds", 2.0) == 0
    model.reset_all(3.0)
    assert model.colour("ChestLeds", 3.0) == 0xFFFFFF
    assert model.colour("EarLeds", 3.0) == 0xFF  # ears on, blue-only


def test_set_intensity_at_once_and_its_range(model: LedModel) -> None:
    model.set_intensity("ChestLeds", 0.5, 1.0)
    assert model.colour("ChestLeds", 1.0) == 0x808080  # 0.5 * 255 rounds to 128
    model.set_intensity("RightEarLeds", 0.25, 1.0)
    assert set(model.colours("RightEarLeds", 1.0).values()) == {64}
    assert model.colour("LeftEarLeds", 1.0) == 0xFF
    for bad in (1.5, -0.1, math.nan):
        with pytest.raises(ALLedsError, match=r"^ALLeds::setIntensity: intensity .* is out of range 0\.\.1$"):
            model.set_intensity("ChestLeds", bad, 2.0)
    assert model.colour("ChestLeds", 2.0) == 0x808080  # a refused call changes nothing


def test_fade_interpolates_from_the_current_value(model: LedModel) -> None:
    assert model.fade("ChestLeds", 0.0, 2.0, 10.0) == 12.0
    assert model.colour("ChestLeds", 9.0) == 0xFFFFFF  # before the fade began
    assert model.colour("ChestLeds", 11.0) == 0x808080
    assert model.colour("ChestLeds", 12.0) == 0x000000
    assert model.colour("ChestLeds", 99.0) == 0x000000
    assert model.settles_at("ChestLeds") == 12.0
    # a new fade halfway through another starts from where the first had got to
    model.fade("EarLeds", 0.0, 2.0, 0.0)
    model.fade("EarLeds", 1.0, 1.0, 1.0)
    assert model.colour("EarLeds", 1.0) == 128
    assert model.colour("EarLeds", 2.0) == 0xFF


@pytest.mark.parametrize("duration", [-1.0, math.inf, math.nan])
def test_bad_durations_are_refused(model: LedModel, duration: float) -> None:
    with pytest.raises(ALLedsError, match=r"^ALLeds::fade: duration .* must be a finite number of seconds >= 0$"):
        model.fade("ChestLeds", 0.0, duration, 0.0)
    with pytest.raises(ALLedsError, match=r"^ALLeds::fadeRGB: duration"):
        model.fade_rgb("ChestLeds", 0xFF0000, duration, 0.0)
    assert model.colour("ChestLeds", 5.0) == 0xFFFFFF
    assert model.settles_at("ChestLeds") == 0.0


def test_fade_rgb_float_form_and_the_ears_blue_channel(model: LedModel) -> None:
    assert model.fade_rgb("ChestLeds", (1.0, 0.5, 0.0), 0.0, 1.0) == 1.0
    assert model.colour("ChestLeds", 1.0) == 0xFF8000  # orange, the Surprise colour
    with pytest.raises(ALLedsError, match=r"^ALLeds::fadeRGB: g 2\.0 is out of range 0\.\.1$"):
        model.fade_rgb("ChestLeds", (0.0, 2.0, 0.0), 0.0, 2.0)
    model.fade_rgb("AllLeds", 0xFF00FF00, 0.0, 3.0)  # only the low 24 bits are the colour
    assert model.colour("FaceLeds", 3.0) == 0x00FF00
    assert model.colour("EarLeds", 3.0) == 0  # green has no blue
    model.fade_rgb("AllLeds", 0x000080, 0.0, 4.0)
    assert model.colour("EarLeds", 4.0) == 0x80
    assert model.led_colour("LeftEarLed1", 4.0) == 0x80


def test_fade_list_rgb_goes_through_every_colour(model: LedModel) -> None:
    model.fade_rgb("ChestLeds", 0x000000, 0.0, 0.0)
    assert model.fade_list_rgb("ChestLeds", [0xFF0000, 0x0000FF], [1.0, 3.0], 0.0) == 3.0
    assert model.colour("ChestLeds", 0.5) == 0x800000
    assert model.colour("ChestLeds", 1.0) == 0xFF0000
    assert model.colour("ChestLeds", 2.0) == 0x800080
    assert model.colour("ChestLeds", 3.0) == 0x0000FF
    assert model.settles_at("ChestLeds") == 3.0


@pytest.mark.parametrize(
    ("rgbs", "times", "message"),
    [
        ([0xFF0000], [1.0, 2.0], "rgbList has 1 colours and timeList 2 times: they must be the same, non-zero length"),
        ([], [], "rgbList has 0 colours and timeList 0 times"),
        ([0xFF0000, 0x00FF00], [2.0, 1.0], r"timeList \[2.0, 1.0\] must not decrease"),
        ([0xFF0000], [-1.0], "duration -1.0 must be a finite number"),
    ],
)
def test_fade_list_rgb_refusals(model: LedModel, rgbs: list[int], times: list[float], message: str) -> None:
    with pytest.raises(ALLedsError, match=r"^ALLeds::fadeListRGB: " + message):
        model.fade_list_rgb("ChestLeds", rgbs, times, 0.0)
    assert model.colour("ChestLeds", 10.0) == 0xFFFFFF


def test_equal_times_in_a_list_jump(model: LedModel) -> None:
    model.fade_list_rgb("ChestLeds", [0xFF0000, 0x0000FF], [1.0, 1.0], 0.0)
    assert model.colour("ChestLeds", 0.5) == 0xFF8080  # halfway from white to red
    assert model.colour("ChestLeds", 1.0) == 0x0000FF


def test_colour_of_a_group_showing_two_colours_is_an_error(model: LedModel) -> None:
    model.fade_rgb("LeftFaceLeds", 0xFF0000, 0.0, 1.0)
    with pytest.raises(ValueError, match=r"^the LEDs of 'FaceLeds' show 2 different colours$"):
        model.colour("FaceLeds", 1.0)
    colours = model.colours("FaceLeds", 1.0)
    assert len(colours) == 16
    assert colours["LeftFaceLed1"] == 0xFF0000 and colours["RightFaceLed8"] == 0xFFFFFF
