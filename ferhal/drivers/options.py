"""A driver's options as data: name, type, default, range and help, for ``ferhal-drive`` and ``ferhal run``.

One declaration serves both places a driver is configured: ``ferhal-drive NAME`` builds its flags
from it, and ``ferhal run`` checks a topology's ``options`` table against it before anything
starts (unknown keys, keys the runner sets itself, wrong types, values out of range, serial URL
schemes outside the allow-list).
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from ferhal.errors import ConfigError

#: option types a plugin may declare
TYPES = ("str", "path", "serial-port", "int", "float", "bool", "strs")
#: keys a driver option may not have: ``ferhal run`` and ``ferhal-drive`` set these themselves
RESERVED = frozenset({
    "broker", "node", "topic", "name", "verbose", "quiet", "v", "q", "help", "h", "version", "wait",
    "allow_port_scheme",
})
#: pyserial URL schemes a serial port may use without ``--allow-port-scheme`` (device paths always)
SERIAL_SCHEMES = ("socket", "rfc2217", "loop")

_NAME_RE = re.compile(r"[a-z][a-z0-9_]{0,31}")
_SCHEME_RE = re.compile(r"[a-z][a-z0-9+.\-]{0,31}")


def check_serial_port(value: str, allowed: Iterable[str] = (), *, where: str = "port") -> str:
    """A device path or a pyserial URL whose scheme is allowed; a ConfigError saying what to do otherwise.

    pyserial treats anything with ``://`` as a URL and some schemes touch files (``spy://…?file=``)
    or search devices (``hwgrep://``): only ``socket://``, ``rfc2217://`` and ``loop://`` pass unless
    the user allows another scheme by name.
    """
    if not isinstance(value, str) or not value or "\x00" in value:
        raise ConfigError(f"{where} = {value!r}: must be a serial device path or URL (/dev/ttyACM0, socket://h:p)")
    if "://" not in value:
        return value
    scheme = value.split("://", 1)[0].lower()
    extra = {s.lower() for s in allowed}
    if scheme not in SERIAL_SCHEMES and scheme not in extra:
        raise ConfigError(
            f"{where} = {value!r}: pyserial URL scheme {scheme}:// is not allowed (only device paths and "
            f"{', '.join(s + '://' for s in SERIAL_SCHEMES)}); pass --allow-port-scheme {scheme} if you mean it"
        )
    return value


def check_scheme_name(name: str) -> str:
    """A scheme name given to ``--allow-port-scheme``: letters, digits, ``+.-`` (no ``://``)."""
    if not isinstance(name, str) or not _SCHEME_RE.fullmatch(name.lower()):
        raise ConfigError(f"--allow-port-scheme {name!r}: expected a scheme name such as spy or hwgrep")
    return name.lower()


@dataclass(frozen=True)
class Option:
    """One option of a driver: ``port``, ``baud``, ...; its flag is ``--port``, ``--baud``."""

    name: str
    type: str
    help: str
    default: Any = None
    required: bool = False
    #: inclusive bounds for numbers (and for the count of a ``strs`` list)
    min: float | None = None
    max: float | None = None
    #: an exclusive lower bound (``above = 0``: must be > 0)
    above: float | None = None
    metavar: str | None = None

    def __post_init__(self) -> None:
        if not _NAME_RE.fullmatch(self.name) or self.name in RESERVED:
            raise ValueError(f"driver option name {self.name!r} is not allowed (reserved or not [a-z][a-z0-9_]*)")
        if self.type not in TYPES:
            raise ValueError(f"driver option {self.name}: unknown type {self.type!r}; types are {', '.join(TYPES)}")

    @property
    def flag(self) -> str:
        """The command-line flag, e.g. ``--min-count`` for ``min_count``."""
        return "--" + self.name.replace("_", "-")

    @property
    def dest(self) -> str:
        """The attribute of the parsed arguments."""
        return self.name

    def rule(self) -> str:
        """What a valid value is, in words (for errors and help)."""
        kind = {"str": "a string", "path": "a file path", "serial-port": "a serial device path or URL",
                "int": "an integer", "float": "a finite number", "bool": "true or false",
                "strs": "a list of names"}[self.type]
        bounds = []
        if self.above is not None:
            bounds.append(f"> {self.above:g}")
        if self.min is not None:
            bounds.append(f">= {self.min:g}")
        if self.max is not None:
            bounds.append(f"<= {self.max:g}")
        return kind + (f" {' and '.join(bounds)}" if bounds else "")

    def check(self, value: Any, where: str | None = None, allow_port_schemes: Iterable[str] = ()) -> Any:
        """``value`` (from TOML, Python or a parsed flag) checked and normalised; a ConfigError otherwise."""
        where = where or self.name
        bad = ConfigError(f"{where} = {value!r}: must be {self.rule()}")
        t = self.type
        if value is None:
            if self.required:
                raise bad
            return None
        if t in ("str", "path", "serial-port"):
            if not isinstance(value, str) or "\x00" in value or (t != "str" and not value):
                raise bad
            if t == "serial-port":
                check_serial_port(value, allow_port_schemes, where=where)
            return value
        if t == "bool":
            if isinstance(value, str) and value.lower() in ("true", "false"):
                return value.lower() == "true"
            if not isinstance(value, bool):
                raise bad
            return value
        if t == "strs":
            items = [value] if isinstance(value, str) else value
            if not isinstance(items, list | tuple) or not all(
                isinstance(x, str) and x and not x.startswith("-") and "\x00" not in x for x in items
            ):
                raise bad
            self._bounds(len(items), bad)
            return list(items)
        if isinstance(value, str):  # a ${variable} substituted into a number
            try:
                value = int(value) if t == "int" else float(value)
            except ValueError:
                raise bad from None
        if isinstance(value, bool) or not isinstance(value, int | float) or (t == "int" and not isinstance(value, int)):
            raise bad
        if t == "float":
            value = float(value)
            if not math.isfinite(value):
                raise bad
        self._bounds(value, bad)
        return value

    def _bounds(self, v: float, bad: ConfigError) -> None:
        if (self.above is not None and not v > self.above) or (self.min is not None and v < self.min) or (
            self.max is not None and v > self.max
        ):
            raise bad

    def to_args(self, value: Any) -> list[str]:
        """``value`` as ``ferhal-drive`` arguments, each value joined to its flag so it cannot be read as one."""
        if value is None:
            return []
        if self.type == "bool":
            return [self.flag if value else "--no-" + self.flag[2:]]
        if self.type == "strs":
            return [f"{self.flag}={v}" for v in value]
        return [f"{self.flag}={value!r}" if self.type == "float" else f"{self.flag}={value}"]

    def _convert(self, text: str) -> Any:
        """argparse ``type=``: the same checks as a topology value (the scheme check comes after parsing)."""
        try:
            return self.check(text, self.flag, allow_port_schemes=()) if self.type != "serial-port" else text
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc).split(": ", 1)[-1]) from None

    def add_to(self, parser: argparse.ArgumentParser | Any) -> None:
        """Add this option's flag to an argparse parser or argument group."""
        default = "" if self.default is None or self.required else self.default
        shown = " ".join(default) if isinstance(default, list | tuple) else str(default).lower() \
            if isinstance(default, bool) else str(default)
        help_text = self.help + (f" (default {shown})" if shown and "default" not in self.help else "")
        kw: dict[str, Any] = {"dest": self.dest, "help": help_text, "default": self.default}
        if self.type == "bool":
            kw["action"] = argparse.BooleanOptionalAction
        elif self.type == "strs":
            kw.update(action="extend", nargs="+", type=self._convert_item, metavar=self.metavar or "NAME",
                      default=None)
        else:
            kw.update(type=self._convert, metavar=self.metavar or self.name.upper(), required=self.required)
        parser.add_argument(self.flag, **kw)

    def _convert_item(self, text: str) -> str:
        if not text or text.startswith("-") or "\x00" in text:
            raise argparse.ArgumentTypeError(f"{text!r}: must be a name")
        return text


__all__ = ["Option", "RESERVED", "SERIAL_SCHEMES", "TYPES", "check_scheme_name", "check_serial_port"]
