"""Face-board commands: a part letter and a two-digit hex code, sent as 3 ASCII bytes (docs/HARDWARE.md §2)."""

from __future__ import annotations

import re
from typing import NamedTuple

from ferhal.errors import ConfigError

#: the board's parts in the order a whole face is written: eyebrows, mouth, eyelids
PARTS: tuple[str, ...] = ("L", "R", "M", "S")
PART_NAMES: dict[str, str] = {"L": "left eyebrow", "R": "right eyebrow", "M": "mouth", "S": "eyelids"}

_HEX2 = re.compile(r"[0-9A-F]{2}")


class Command(NamedTuple):
    """One board command: ``part`` in LRMS and an 8-bit ``code``."""

    part: str
    code: int

    @property
    def text(self) -> str:
        """The command as the board reads it, e.g. ``"M0B"``."""
        return f"{self.part}{self.code:02X}"

    def encode(self) -> bytes:
        """The 3 bytes on the wire (no terminator)."""
        return self.text.encode("ascii")


def parse_code(value: str, *, field: str) -> int:
    """Read two uppercase hex digits (``"0B"``) into an int; ConfigError naming ``field`` otherwise."""
    if not isinstance(value, str) or not _HEX2.fullmatch(value):
        raise ConfigError(f"{field}: {value!r} is not a code: expected two uppercase hex digits (00..FF)")
    return int(value, 16)


def parse_command(value: str | bytes, *, field: str = "command") -> Command:
    """Validate a raw command such as ``"L04"``: a letter in LRMS then two uppercase hex digits."""
    if isinstance(value, bytes | bytearray):
        try:
            value = bytes(value).decode("ascii")
        except UnicodeDecodeError:
            raise ConfigError(f"{field}: {value!r} is not ASCII: a command is 3 ASCII bytes like 'L04'") \
                from None
    if not isinstance(value, str):
        raise ConfigError(f"{field}: {value!r} is not a string: a command is 3 characters like 'L04'")
    if len(value) != 3:
        raise ConfigError(
            f"{field}: {value!r} has {len(value)} characters: a command is exactly 3 "
            "(a part letter L, R, M or S and two uppercase hex digits, e.g. 'L04')"
        )
    part, code = value[0], value[1:]
    if part not in PARTS:
        raise ConfigError(
            f"{field}: {value!r} starts with {part!r}: the part letter must be one of L, R, M, S"
        )
    return Command(part, parse_code(code, field=f"{field} {value!r}"))


def order(commands: dict[str, int]) -> list[Command]:
    """The commands for the given parts in wire order L, R, M, S."""
    return [Command(p, commands[p]) for p in PARTS if p in commands]
