"""The pure core of the Pepper driver: an Expression becomes the exact list of ALLeds calls, no I/O."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ferhal.errors import ConfigError
from ferhal.protocol.categories import Expression

from .palette import Palette

#: eyes and shoulders (docs/HARDWARE.md §3); the ears are blue-only, so a colour means little there
DEFAULT_GROUPS: tuple[str, ...] = ("FaceLeds", "ChestLeds")
#: seconds; the reference interface's fade
DEFAULT_FADE = 0.5
DEFAULT_INTENSITY = 1.0


@dataclass(frozen=True)
class LedCall:
    """One ALLeds method call: ``getattr(ALLeds, method)(*args)``."""

    method: str
    args: tuple[Any, ...]


def scale_colour(colour: int, intensity: float) -> int:
    """Scale each channel of 0x00RRGGBB by ``intensity`` (0..1), rounding to the nearest level."""
    r, g, b = (colour >> 16) & 0xFF, (colour >> 8) & 0xFF, colour & 0xFF
    r, g, b = (min(255, int(c * intensity + 0.5)) for c in (r, g, b))
    return (r << 16) | (g << 8) | b


def _check_groups(groups: Iterable[str] | None) -> tuple[str, ...]:
    if groups is None:
        return DEFAULT_GROUPS
    if isinstance(groups, str):
        groups = [groups]
    out: list[str] = []
    for g in groups:
        if not isinstance(g, str) or not g.strip():
            raise ConfigError(f"groups: {g!r} is not a group name: expected a name like 'FaceLeds'")
        if g not in out:
            out.append(g)
    if not out:
        raise ConfigError("groups: the list is empty: name at least one LED group (e.g. FaceLeds ChestLeds)")
    return tuple(out)


def _check_number(name: str, value: Any, low: float, high: float | None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name}: {value!r} is not a number")
    v = float(value)
    if math.isnan(v) or v < low or (high is not None and v > high) or math.isinf(v):
        bound = f"{low}..{high}" if high is not None else f">= {low}"
        raise ConfigError(f"{name}: {value!r} is out of range: it must be {bound}")
    return v


@dataclass(frozen=True)
class LedConfig:
    """What the driver sends: the palette, the LED groups, the fade (s) and the intensity scale (0..1)."""

    palette: Palette = field(default_factory=Palette.default)
    groups: tuple[str, ...] = DEFAULT_GROUPS
    fade: float = DEFAULT_FADE
    intensity: float = DEFAULT_INTENSITY

    def __post_init__(self) -> None:
        if not isinstance(self.palette, Palette):
            raise ConfigError(f"palette: {self.palette!r} is not a Palette")
        object.__setattr__(self, "groups", _check_groups(self.groups))
        object.__setattr__(self, "fade", _check_number("fade", self.fade, 0.0, None))
        object.__setattr__(self, "intensity", _check_number("intensity", self.intensity, 0.0, 1.0))

    def colour_for(self, expression: Expression | str | int) -> int:
        """The colour 0x00RRGGBB the LEDs show for ``expression``, intensity applied."""
        return scale_colour(self.palette[Expression.parse(expression)], self.intensity)

    def calls_for_colour(self, colour: int) -> list[LedCall]:
        """The calls that fade every group to ``colour``: one ``fadeRGB(group, colour, fade)`` each."""
        return [LedCall("fadeRGB", (group, colour, self.fade)) for group in self.groups]


class LedPlanner:
    """Remembers the colour last sent, so that an unchanged colour makes no call (not thread-safe)."""

    def __init__(self, config: LedConfig) -> None:
        self.config = config
        self.sent: int | None = None

    def plan(self, expression: Expression | str | int) -> list[LedCall]:
        """The calls that make the robot show ``expression``; empty if its colour is already shown."""
        return self.plan_colour(self.config.colour_for(expression))

    def plan_colour(self, colour: int) -> list[LedCall]:
        """The calls for ``colour``, or none when it is the colour last sent; marks it sent."""
        if colour == self.sent:
            return []
        self.sent = colour
        return self.config.calls_for_colour(colour)

    def forget(self) -> None:
        """Forget what was sent (after a reconnect the robot's LEDs are unknown)."""
        self.sent = None


def plan_calls(
    expression: Expression | str | int, config: LedConfig, previous: int | None = None
) -> Sequence[LedCall]:
    """A one-shot form of :class:`LedPlanner`: the calls for ``expression`` given the colour shown now."""
    colour = config.colour_for(expression)
    return [] if colour == previous else config.calls_for_colour(colour)


__all__ = [
    "DEFAULT_FADE",
    "DEFAULT_GROUPS",
    "DEFAULT_INTENSITY",
    "LedCall",
    "LedConfig",
    "LedPlanner",
    "plan_calls",
    "scale_colour",
]
