"""The 8 expression categories of protocol v1, in the AffectNet order ESR-9 uses."""

from __future__ import annotations

from .enums import ReadableIntEnum
from .errors import FerhalError


class Expression(ReadableIntEnum):
    """A facial-expression category; the integer value is the wire code (docs/PROTOCOL.md §1)."""

    NEUTRAL = 0
    HAPPY = 1
    SAD = 2
    SURPRISE = 3
    FEAR = 4
    DISGUST = 5
    ANGER = 6
    CONTEMPT = 7

    @classmethod
    def from_name(cls, name: str) -> Expression:
        """Look a category up by name, case-insensitively (``"happy"``, ``"Happy"``, ``"HAPPY"``)."""
        if not isinstance(name, str):
            raise FerhalError(f"expression name must be a string, got {name!r}")
        try:
            return cls[name.strip().upper()]
        except KeyError:
            choices = ", ".join(m.name.lower() for m in cls)
            raise FerhalError(f"unknown expression {name!r}: expected one of {choices}") from None

    @classmethod
    def parse(cls, value: str | int | Expression) -> Expression:
        """Accept an Expression, its wire code, or its name (any case)."""
        if isinstance(value, Expression):
            return value
        if isinstance(value, int) and not isinstance(value, bool):
            try:
                return cls(value)
            except ValueError:
                raise FerhalError(f"expression code {value} is out of range 0..7") from None
        if isinstance(value, str):
            if value.strip().isdigit():
                return cls.parse(int(value))
            return cls.from_name(value)
        raise FerhalError(f"cannot read an expression from {value!r}")

    @classmethod
    def _missing_(cls, value: object) -> Expression | None:
        if isinstance(value, str):
            try:
                return cls[value.strip().upper()]
            except KeyError:
                return None
        return None

    @property
    def label(self) -> str:
        """The category's display name, e.g. ``"Happy"``."""
        return self.name.capitalize()
