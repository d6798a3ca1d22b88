"""The ``pepper`` entry in ``ferhal.drivers``: open the Pepper LED driver from Python or ``ferhal-drive``."""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, ClassVar

from ferhal.drivers import Driver, DriverPlugin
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
        return Palette.from_mapping(value)
    if isinstance(value, str | Path):
        return Palette.from_file(value)
    raise ConfigError(f"palette: {value!r} is not a palette: pass a TOML file path, a mapping or a Palette")


class PepperLedsPlugin(DriverPlugin):
    """Pepper's eye and shoulder LEDs over NAOqi ALLeds (needs the ``naoqi`` extra)."""

    name: ClassVar[str] = "pepper"
    default_topic: ClassVar[str] = "ferhal/expressions/pepper"
    summary: ClassVar[str] = "Pepper eye/shoulder LED colours over NAOqi ALLeds (tcp://<ip>:9559)"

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

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """``--url`` (required), ``--groups``, ``--palette FILE``, ``--fade``, ``--intensity``."""
        parser.add_argument("--url", required=True, help="the robot's NAOqi URL, tcp://<robot-ip>:9559")
        parser.add_argument("--groups", nargs="+", metavar="GROUP", default=None,
                            help=f"ALLeds groups to colour (default: {' '.join(DEFAULT_GROUPS)})")
        parser.add_argument("--palette", metavar="FILE", default=None,
                            help="TOML file with a [palette] table overriding category colours")
        parser.add_argument("--fade", type=float, default=DEFAULT_FADE,
                            help=f"fade duration in seconds (default {DEFAULT_FADE})")
        parser.add_argument("--intensity", type=float, default=DEFAULT_INTENSITY,
                            help="scale of the colour channels, 0..1 (default 1)")

    @classmethod
    def open_from_args(cls, args: argparse.Namespace) -> Driver:
        """Open the driver from parsed ``ferhal-drive pepper`` options."""
        return cls.open(url=args.url, groups=args.groups, palette=args.palette, fade=args.fade,
                        intensity=args.intensity)


__all__ = ["PepperLedsPlugin"]
