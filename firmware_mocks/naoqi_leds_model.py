"""The state of Pepper's LEDs as ALLeds keeps it: every actuator's value, with fades interpolated in time.

Pure (no I/O, no threads): every method takes the time ``now`` (seconds, any monotonic clock).
Written from docs/HARDWARE.md §3; imports no driver code.
"""

from __future__ import annotations

import math
import tomllib
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

LAYOUT_RESOURCE = "naoqi_leds.toml"
_CHANNELS = ("Red", "Green", "Blue")


class ALLedsError(RuntimeError):
    """What ALLeds raises for a bad call (an unknown name, a bad colour, mismatched lists)."""


@dataclass(frozen=True)
class Actuator:
    """One channel NAOqi lists in ``listLEDs()``: ``channel`` is Red/Green/Blue, or Mono for the ears."""

    name: str
    led: str
    channel: str
    reset: float


@dataclass
class Layout:
    """Pepper's LEDs: actuators, physical LEDs (name -> actuators), groups (name -> actuators), colours."""

    actuators: dict[str, Actuator] = field(default_factory=dict)
    leds: dict[str, tuple[str, ...]] = field(default_factory=dict)
    groups: dict[str, tuple[str, ...]] = field(default_factory=dict)
    colours: dict[str, int] = field(default_factory=dict)
    #: eye/ear rings for drawing: ring name -> LED names in angle order, with the angles
    rings: dict[str, list[tuple[int, str]]] = field(default_factory=dict)

    @classmethod
    def pepper(cls) -> Layout:
        """The layout in the package's ``naoqi_leds.toml``."""
        text = resources.files(__package__).joinpath(LAYOUT_RESOURCE).read_text("utf-8")
        return cls.from_toml(tomllib.loads(text))

    @classmethod
    def from_toml(cls, doc: dict[str, Any]) -> Layout:
        """Expand the name patterns of the layout file into actuators, LEDs and groups."""
        lay = cls(colours={str(k): int(v) for k, v in doc["colours"].items()})

        def add_led(led: str, names: list[str], channels: Sequence[str], reset: float) -> None:
            for name, channel in zip(names, channels, strict=True):
                lay.actuators[name] = Actuator(name, led, channel, reset)
            lay.leds[led] = tuple(names)

        eyes = doc["eyes"]
        rgb = int(eyes["reset"])
        pairs: dict[str, list[str]] = {}
        for side in eyes["sides"]:
            side_names: list[str] = []
            ring = lay.rings.setdefault(f"{side}Eye", [])
            for i, angle in enumerate(eyes["angles"]):
                led = eyes["led"].format(side=side, number=i + 1)
                names = [eyes["actuator"].format(channel=c, side=side, angle=angle) for c in _CHANNELS]
                add_led(led, names, _CHANNELS, 0.0)
                _set_rgb_reset(lay, names, rgb)
                side_names += names
                ring.append((int(angle), led))
                pairs.setdefault(eyes["pair"].format(index=i), []).extend(names)
            lay.groups[eyes["side_group"].format(side=side)] = tuple(side_names)
        for name, names in pairs.items():
            lay.groups[name] = tuple(names)

        chest = doc["chest"]
        names = [chest["actuator"].format(channel=c) for c in _CHANNELS]
        add_led(chest["led"], names, _CHANNELS, 0.0)
        _set_rgb_reset(lay, names, int(chest["reset"]))

        ears = doc["ears"]
        for side in ears["sides"]:
            side_names = []
            ring = lay.rings.setdefault(f"{side}Ear", [])
            for i, angle in enumerate(ears["angles"]):
                led = ears["led"].format(side=side, number=i + 1)
                name = ears["actuator"].format(side=side, angle=angle)
                add_led(led, [name], ("Mono",), float(ears["reset"]))
                side_names.append(name)
                ring.append((int(angle), led))
            lay.groups[ears["side_group"].format(side=side)] = tuple(side_names)

        for led, channels in lay.leds.items():  # every physical LED is a group of its own channels
            lay.groups.setdefault(led, channels)
        for group, members in doc["groups"].items():
            out: list[str] = []
            for member in members:
                out += lay.resolve(member)
            lay.groups[group] = tuple(dict.fromkeys(out))
        return lay

    def resolve(self, name: str) -> tuple[str, ...]:
        """The actuators of a group, an LED or an actuator name; KeyError if it names none."""
        if name in self.groups:
            return self.groups[name]
        if name in self.actuators:
            return (name,)
        raise KeyError(name)


def _set_rgb_reset(lay: Layout, names: list[str], rgb: int) -> None:
    for name, value in zip(names, _split(rgb), strict=True):
        a = lay.actuators[name]
        lay.actuators[name] = Actuator(a.name, a.led, a.channel, value)


def _split(rgb: int) -> tuple[float, float, float]:
    """0x00RRGGBB -> (r, g, b) in 0..1."""
    return (((rgb >> 16) & 0xFF) / 255.0, ((rgb >> 8) & 0xFF) / 255.0, (rgb & 0xFF) / 255.0)


def _level(value: float) -> int:
    return max(0, min(255, int(value * 255.0 + 0.5)))


class LedModel:
    """Every actuator's value as piecewise-linear keyframes: a query at time t interpolates."""

    def __init__(self, layout: Layout | None = None) -> None:
        self.layout = layout if layout is not None else Layout.pepper()
        self._frames: dict[str, list[tuple[float, float]]] = {}
        self.reset_all(0.0)

    # -- names ------------------------------------------------------------------------------------

    def actuators_of(self, method: str, name: Any) -> tuple[str, ...]:
        """The actuators ``name`` covers, or the ALLedsError NAOqi gives for an unknown name."""
        if not isinstance(name, str):
            raise ALLedsError(f"ALLeds::{method}: the name must be a string, got {name!r}")
        try:
            return self.layout.resolve(name)
        except KeyError:
            raise ALLedsError(
                f"ALLeds::{method}: {name!r} is neither a group nor an LED (see listGroups(), listLEDs())"
            ) from None

    def colour_by_name(self, method: str, colour: str) -> int:
        """fadeRGB's colour names (white, red, green, blue, yellow, magenta, cyan)."""
        try:
            return self.layout.colours[colour]
        except KeyError:
            known = ", ".join(self.layout.colours)
            raise ALLedsError(f"ALLeds::{method}: unknown colour name {colour!r}: expected {known}") from None

    # -- commands ---------------------------------------------------------------------------------

    def reset_all(self, now: float) -> None:
        """Every actuator to its default state at once."""
        self._frames = {a.name: [(now, a.reset)] for a in self.layout.actuators.values()}

    def reset(self, name: str, now: float) -> None:
        """The actuators of ``name`` to their default state at once."""
        for a in self.actuators_of("reset", name):
            self._frames[a] = [(now, self.layout.actuators[a].reset)]

    def set_intensity(self, name: str, intensity: float, now: float) -> None:
        """Every actuator of ``name`` to ``intensity`` (0..1) at once."""
        actuators = self.actuators_of("setIntensity", name)
        level = _check_unit("setIntensity", "intensity", intensity)
        for a in actuators:
            self._frames[a] = [(now, level)]

    def fade(self, name: str, intensity: float, duration: float, now: float) -> float:
        """Every actuator of ``name`` to ``intensity`` over ``duration`` s; returns when it ends."""
        actuators = self.actuators_of("fade", name)
        level = _check_unit("fade", "intensity", intensity)
        d = _check_duration("fade", duration)
        for a in actuators:
            self._fade_to(a, [(d, level)], now)
        return now + d

    def fade_rgb(
        self, name: str, rgb: int | tuple[float, float, float], duration: float, now: float
    ) -> float:
        """Fade ``name`` to the colour over ``duration`` s (ears take its blue); returns when it ends."""
        actuators = self.actuators_of("fadeRGB", name)
        if isinstance(rgb, tuple):
            r, g, b = (_check_unit("fadeRGB", n, v) for n, v in zip("rgb", rgb, strict=True))
            channels = (r, g, b)
        else:
            channels = _split(int(rgb) & 0xFFFFFF)
        d = _check_duration("fadeRGB", duration)
        for a in actuators:
            self._fade_to(a, [(d, self._channel_value(a, channels))], now)
        return now + d

    def fade_list_rgb(self, name: str, rgbs: Sequence[int], times: Sequence[float], now: float) -> float:
        """Through each colour ``rgbs[i]`` at ``times[i]`` s after now; returns when the last is reached."""
        actuators = self.actuators_of("fadeListRGB", name)
        if len(rgbs) != len(times) or not rgbs:
            raise ALLedsError(
                f"ALLeds::fadeListRGB: rgbList has {len(rgbs)} colours and timeList {len(times)} times: "
                "they must be the same, non-zero length"
            )
        ts = [_check_duration("fadeListRGB", t) for t in times]
        if any(b < a for a, b in zip(ts, ts[1:], strict=False)):
            raise ALLedsError(f"ALLeds::fadeListRGB: timeList {list(times)} must not decrease")
        colours = [_split(int(c) & 0xFFFFFF) for c in rgbs]
        for a in actuators:
            self._fade_to(a, [(t, self._channel_value(a, c)) for t, c in zip(ts, colours, strict=True)], now)
        return now + ts[-1]

    def _channel_value(self, actuator: str, rgb: tuple[float, float, float]) -> float:
        channel = self.layout.actuators[actuator].channel
        return rgb[{"Red": 0, "Green": 1, "Blue": 2, "Mono": 2}[channel]]

    def _fade_to(self, actuator: str, steps: list[tuple[float, float]], now: float) -> None:
        frames = [(now, self.value(actuator, now))]
        frames += [(now + t, v) for t, v in steps]
        self._frames[actuator] = frames

    # -- queries ----------------------------------------------------------------------------------

    def value(self, actuator: str, t: float) -> float:
        """The actuator's value (0..1) at time ``t``: linear between keyframes, the last after the end."""
        frames = self._frames[actuator]
        i = bisect_right(frames, t, key=lambda f: f[0])
        if i == 0:
            return frames[0][1]
        if i == len(frames):
            return frames[-1][1]
        (t0, v0), (t1, v1) = frames[i - 1], frames[i]
        return v1 if t1 <= t0 else v0 + (v1 - v0) * (t - t0) / (t1 - t0)

    def settles_at(self, name: str) -> float:
        """When the last running fade of ``name`` ends."""
        return max(self._frames[a][-1][0] for a in self.actuators_of("query", name))

    def led_colour(self, led: str, t: float) -> int:
        """An LED's colour 0x00RRGGBB at ``t`` (an ear LED shows as blue)."""
        names = self.layout.leds[led]
        if len(names) == 1:
            return _level(self.value(names[0], t))
        r, g, b = (_level(self.value(n, t)) for n in names)
        return (r << 16) | (g << 8) | b

    def colours(self, name: str, t: float) -> dict[str, int]:
        """Colour of every LED that ``name`` (a group, LED or actuator) touches, at ``t``."""
        leds = dict.fromkeys(self.layout.actuators[a].led for a in self.actuators_of("query", name))
        return {led: self.led_colour(led, t) for led in leds}

    def colour(self, name: str, t: float) -> int:
        """The one colour all LEDs of ``name`` show at ``t``; ValueError if they differ."""
        values = set(self.colours(name, t).values())
        if len(values) != 1:
            raise ValueError(f"the LEDs of {name!r} show {len(values)} different colours")
        return values.pop()


def _check_unit(method: str, what: str, value: Any) -> float:
    v = float(value)
    if math.isnan(v) or not 0.0 <= v <= 1.0:
        raise ALLedsError(f"ALLeds::{method}: {what} {value!r} is out of range 0..1")
    return v


def _check_duration(method: str, value: Any) -> float:
    v = float(value)
    if math.isnan(v) or math.isinf(v) or v < 0.0:
        raise ALLedsError(f"ALLeds::{method}: duration {value!r} must be a finite number of seconds >= 0")
    return v


__all__ = ["ALLedsError", "Actuator", "Layout", "LedModel", "LAYOUT_RESOURCE"]
