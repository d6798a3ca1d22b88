"""The Pepper palette as a mapping: its repr, length, equality, and the rules for a palette built whole (every
category needs a colour), with docs/HARDWARE.md §3's colours written out here as the oracle."""

from __future__ import annotations

import pytest

from ferhal.drivers.pepper_leds.palette import Palette
from ferhal.errors import ConfigError
from ferhal.protocol import Expression

#: docs/HARDWARE.md §3, in category order (neutral, happy, sad, surprise, fear, disgust, anger, contempt)
HARDWARE_MD = (0xFFFFFF, 0x00FF00, 0x0000FF, 0xFF8000, 0xFFFF00, 0xFF00FF, 0xFF0000, 0x00FFFF)


def test_the_default_palette_reads_as_hardware_md() -> None:
    p = Palette.default()
    assert len(p) == 8
    assert [p[e] for e in Expression] == list(HARDWARE_MD)
    assert repr(p) == ("Palette(neutral=0xFFFFFF, happy=0x00FF00, sad=0x0000FF, surprise=0xFF8000, fear=0xFFFF00, "
                       "disgust=0xFF00FF, anger=0xFF0000, contempt=0x00FFFF)")


def test_equality_is_by_colours_and_only_with_palettes() -> None:
    p = Palette.default()
    same = Palette(dict(zip(Expression, HARDWARE_MD, strict=True)))
    assert p == same and hash(p) == hash(same)
    assert p != Palette.from_mapping({"happy": 0x000001})
    assert p != dict(zip(Expression, HARDWARE_MD, strict=True))  # a plain dict is not a palette
    assert p.__eq__(42) is NotImplemented


def test_a_palette_built_whole_needs_every_category() -> None:
    with pytest.raises(ConfigError, match="^palette: no colour for sad, contempt: every category needs one$"):
        Palette({e: 0 for e in Expression if e not in (Expression.SAD, Expression.CONTEMPT)})
    with pytest.raises(ConfigError, match=r"^base\.toml: no colour for anger, contempt, disgust, fear, neutral, sad, "
                                          r"surprise: every category needs one$"):
        Palette._from_toml_text("[palette]\nhappy = 0x00FF00\n", "base.toml", base=None)
