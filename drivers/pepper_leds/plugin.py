"""The ``pepper`` entry in ``ferhal.drivers``: open the Pepper LED driver from Python or ``ferhal-drive``."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, ClassVar

from ferhal.drivers import Driver, DriverPlugin, Option
from ferhal.errors import ConfigError

from .core import DEFAULT_FADE, DEFAULT_GROUPS, DEFAULT_INTENSITY, LedConfig
from .palette import Palette


def _palette(value: Palette | Mapping[str, Any] | str | Path | None) -> Palette:
    """A Palette from None (the default), a Palette, a {category: colour} mapping or a TOML file path."""
    if value is None:
        return Palette.default()
    if isinstance(value, Palette):
        return value
    if isinstance(value, Mapping):
        return Palette.from_mapping(value)  # type: ignore[arg-type]  # a Palette was returned above
    if isinstance(value, str | Path):
        return Palette.from_file(value)
    raise ConfigError(f"palette: {value!r} is not a palette: pass a TOML file path, a mapping or a Palette")


class PepperLedsPlugin(DriverPlugin):
    """Pepper's eye and shoulder LEDs over NAOqi ALLeds (needs the ``naoqi`` extra)."""

    name: ClassVar[str] = "pepper"
    default_topic: ClassVar[str] = "ferhal/expressions/pepper"
    summary: ClassVar[str] = "Pepper eye/shoulder LED colours over NAOqi ALLeds (tcp://<ip>:9559)"
    options: ClassVar[tuple[Option, ...]] = (
        Option("url", "str", required=True, help="the robot's NAOqi URL, tcp://<robot-ip>:9559"),
        Option("groups", "strs", default=DEFAULT_GROUPS, min=1, max=32, metavar="GROUP",
               help="ALLeds groups to colour"),
        Option("palette", "path", metavar="FILE", help="TOML file with a [palette] table overriding category colours"),
        Option("fade", "float", default=DEFAULT_FADE, min=0, max=3600, metavar="SECONDS", help="fade duration"),
        Option("intensity", "float", default=DEFAULT_INTENSITY, min=0, max=1, help="scale of the colour channels"),
    )

    @classmethod
    def open(
        cls,
        url: str | None = None,
        groups: Iterable[str] | None = None,
        palette: Palette | Mapping[str, Any] | str | Path | None = None,
        fade: float = DEFAULT_FADE,
        intensity: float = DEFAULT_INTENSITY,
        **kwargs: Any,
    ) -> Driver:
        """Connect to ALLeds at ``url``; ``timeout`` and ``backoff=(first, max)`` tune the shell."""
        from .client import PepperLeds

        if url is None:
            raise ConfigError("url: missing: the Pepper driver needs the robot's NAOqi URL, tcp://<robot-ip>:9559")
        unknown = sorted(set(kwargs) - {"timeout", "backoff"})
        if unknown:
            raise ConfigError(
                f"pepper driver: unknown option(s) {', '.join(unknown)}: "
                "expected url, groups, palette, fade, intensity, timeout, backoff"
            )
        config = LedConfig(
            palette=_palette(palette),
            groups=tuple(groups) if groups is not None else DEFAULT_GROUPS,
            fade=fade,
            intensity=intensity,
        )
        return PepperLeds(url, config, **kwargs)


__all__ = ["PepperLedsPlugin"]
