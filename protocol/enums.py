"""A base for the public integer enums that prints ``Expression.HAPPY`` rather than ``1``."""

from __future__ import annotations

from enum import IntEnum


class ReadableIntEnum(IntEnum):
    """An IntEnum whose ``repr``/``str`` name the member; ``format()`` and the value stay the integer."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}.{self.name}"

    def __str__(self) -> str:
        return f"{type(self).__name__}.{self.name}"

    def __format__(self, spec: str) -> str:
        return format(int(self), spec)  # f"{e}" stays the wire code, as before
