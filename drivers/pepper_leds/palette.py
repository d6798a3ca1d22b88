"""The Pepper palette: expression category -> LED colour 0x00RRGGBB, read from TOML and validated."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

from ferhal.errors import ConfigError
from ferhal.protocol.categories import Expression

#: the package data file holding docs/HARDWARE.md's palette
DEFAULT_PALETTE_RESOURCE = "palette.toml"

_MAX_RGB = 0xFFFFFF


def _parse_colour(where: str, key: str, value: Any) -> int:
    """One colour: an int 0..0xFFFFFF or a ``"#RRGGBB"`` string; anything else is a ConfigError."""
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise ConfigError(
            f"{where}: palette.{key} = {value!r} has type {type(value).__name__}: "
            "a colour must be an integer 0x000000..0xFFFFFF or a string '#RRGGBB'"
        )
    if isinstance(value, str):
        text = value.strip()
        digits = text[1:] if text.startswith("#") else ""
        if len(digits) != 6 or any(c not in "0123456789abcdefABCDEF" for c in digits):
            raise ConfigError(f"{where}: palette.{key} = {value!r} is not a colour string #RRGGBB")
        return int(digits, 16)
    if not 0 <= value <= _MAX_RGB:
        raise ConfigError(
            f"{where}: palette.{key} = {value:#x} is out of range: a colour is 0x000000..0xFFFFFF"
        )
    return value


class Palette(Mapping[Expression, int]):
    """An immutable mapping from every Expression to a colour 0x00RRGGBB."""

    __slots__ = ("_colours",)

    def __init__(self, colours: Mapping[Expression, int]) -> None:
        missing = [e.name.lower() for e in Expression if e not in colours]
        if missing:
            raise ConfigError(f"palette: no colour for {', '.join(missing)}: every category needs one")
        for expression, colour in colours.items():
            _parse_colour("palette", Expression(expression).name.lower(), colour)
        self._colours = MappingProxyType({Expression(e): int(c) for e, c in colours.items()})

    def __getitem__(self, key: Expression) -> int:
        return self._colours[Expression.parse(key)]

    def __iter__(self) -> Any:
        return iter(self._colours)

    def __len__(self) -> int:
        return len(self._colours)

    def __repr__(self) -> str:
        body = ", ".join(f"{e.name.lower()}=0x{c:06X}" for e, c in self._colours.items())
        return f"Palette({body})"

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Palette):
            return dict(self._colours) == dict(other._colours)
        return NotImplemented

    def __hash__(self) -> int:
        return hash(tuple(sorted(self._colours.items())))

    @classmethod
    def default(cls) -> Palette:
        """docs/HARDWARE.md's palette, from the package's ``palette.toml``."""
        text = resources.files(__package__).joinpath(DEFAULT_PALETTE_RESOURCE).read_text("utf-8")
        return cls._from_toml_text(text, f"<package {DEFAULT_PALETTE_RESOURCE}>", base=None)

    @classmethod
    def from_file(cls, path: str | Path, base: Palette | None = None) -> Palette:
        """The palette in TOML file ``path``, laid over ``base`` (default: the package's palette)."""
        where = str(path)
        try:
            text = Path(path).read_text("utf-8")
        except OSError as exc:
            raise ConfigError(f"{where}: cannot read palette file: {exc.strerror or exc}") from exc
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{where}: palette file is not UTF-8 text: {exc}") from exc
        return cls._from_toml_text(text, where, base=cls.default() if base is None else base)

    @classmethod
    def from_mapping(
        cls, data: Mapping[str, Any], where: str = "palette", base: Palette | None = None
    ) -> Palette:
        """A palette from ``{category name: colour}``, laid over ``base`` (default: the package's)."""
        base = cls.default() if base is None else base
        colours: dict[Expression, int] = dict(base._colours)
        known = {e.name.lower(): e for e in Expression}
        for key, value in data.items():
            if not isinstance(key, str) or key.strip().lower() not in known:
                choices = ", ".join(known)
                raise ConfigError(f"{where}: unknown category {key!r} in palette: expected one of {choices}")
            colours[known[key.strip().lower()]] = _parse_colour(where, key, value)
        return cls(colours)

    @classmethod
    def _from_toml_text(cls, text: str, where: str, base: Palette | None) -> Palette:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{where}: not valid TOML: {exc}") from exc
        extra = sorted(set(doc) - {"palette"})
        if extra:
            raise ConfigError(f"{where}: unknown top-level key(s) {', '.join(extra)}: only [palette] is read")
        table = doc.get("palette")
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: no [palette] table (lines category = 0xRRGGBB under [palette])")
        if base is None:
            known = {e.name.lower() for e in Expression}
            missing = sorted(known - {str(k).lower() for k in table})
            if missing:
                raise ConfigError(f"{where}: no colour for {', '.join(missing)}: every category needs one")
            base = cls({e: 0 for e in Expression})
        return cls.from_mapping(table, where=where, base=base)


__all__ = ["Palette", "DEFAULT_PALETTE_RESOURCE"]
