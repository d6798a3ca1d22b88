"""Pepper LED driver: Expression -> ALLeds calls over NAOqi (qi).

The pure core (:class:`Palette`, :class:`LedConfig`, :class:`LedPlanner`, :class:`LedCall`) needs no
libqi; :class:`PepperLeds` (the I/O shell) imports ``qi`` when opened (extra ``ferhal[naoqi]``).
"""

from __future__ import annotations

from typing import Any

from .core import DEFAULT_FADE, DEFAULT_GROUPS, DEFAULT_INTENSITY, LedCall, LedConfig, LedPlanner, plan_calls
from .palette import Palette
from .plugin import PepperLedsPlugin

__all__ = [
    "DEFAULT_FADE",
    "DEFAULT_GROUPS",
    "DEFAULT_INTENSITY",
    "LedCall",
    "LedConfig",
    "LedPlanner",
    "Palette",
    "PepperLeds",
    "PepperLedsPlugin",
    "plan_calls",
]


def __getattr__(name: str) -> Any:
    """Import the qi shell lazily, so the core works without libqi."""
    if name == "PepperLeds":
        from .client import PepperLeds

        return PepperLeds
    raise AttributeError(name)
