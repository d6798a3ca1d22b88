"""The emotion table: named faces (``hap`` -> L, R, M, S codes), bundled as TOML or from emotions.ini."""

from __future__ import annotations

import logging
import re
import tomllib
from collections.abc import Iterator, Mapping
from importlib import resources
from pathlib import Path

from ferhal.errors import ConfigError

from .commands import PARTS, parse_code

log = logging.getLogger(__name__)

#: one emotion: part letter -> code, or None for "leave that part unchanged" (``**``)
Emotion = dict[str, int | None]

_NAME = re.compile(r"[A-Za-z0-9_]+")
_INDEX = re.compile(r"E([1-9][0-9]*)")
_INI_CODE = re.compile(r"([0-9A-Fa-f]{2}|\*\*)[hH]")


class EmotionTable(Mapping[str, Emotion]):
    """An immutable name -> Emotion table; ``source`` says where it came from (for error messages)."""

    def __init__(self, emotions: Mapping[str, Emotion], source: str) -> None:
        self._emotions = {name: dict(codes) for name, codes in emotions.items()}
        self.source = source

    def __getitem__(self, name: str) -> Emotion:
        try:
            return dict(self._emotions[name])
        except KeyError:
            known = ", ".join(self._emotions) or "none"
            raise ConfigError(
                f"unknown emotion {name!r} in {self.source}: known emotions are {known}"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self._emotions

    def __iter__(self) -> Iterator[str]:
        return iter(self._emotions)

    def __len__(self) -> int:
        return len(self._emotions)

    def __repr__(self) -> str:
        return f"EmotionTable({len(self)} emotions from {self.source})"


def _toml_code(value: object, field: str) -> int | None:
    if value == "**":
        return None
    return parse_code(value, field=field)  # type: ignore[arg-type]


def emotions_from_toml(data: Mapping[str, object], source: str) -> EmotionTable:
    """Build a table from parsed TOML: ``neu = { L = "02", R = "02", M = "08", S = "38" }`` ("**" = keep)."""
    table: dict[str, Emotion] = {}
    for name, entry in data.items():
        if not _NAME.fullmatch(name):
            raise ConfigError(f"{source}: emotion name {name!r} must be letters, digits or '_'")
        if not isinstance(entry, dict):
            raise ConfigError(f"{source}: emotion {name!r} must be a table of L, R, M, S codes")
        unknown = set(entry) - set(PARTS)
        missing = set(PARTS) - set(entry)
        if unknown or missing:
            raise ConfigError(
                f"{source}: emotion {name!r} has keys {sorted(entry)}: it must have exactly L, R, M, S"
            )
        table[name] = {p: _toml_code(entry[p], f"{source}: emotion {name!r} part {p}") for p in PARTS}
    return EmotionTable(table, source)


def load_emotions_toml(path: str | Path) -> EmotionTable:
    """Read an emotion table from a TOML file in the bundled ``emotions.toml`` layout."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read emotion table {path}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    return emotions_from_toml(data, str(path))


def default_emotions() -> EmotionTable:
    """The bundled table: icub-main's current emotions.ini (docs/HARDWARE.md §2)."""
    text = resources.files(__package__).joinpath("emotions.toml").read_text(encoding="utf-8")
    return emotions_from_toml(tomllib.loads(text), "the bundled emotions.toml")


def parse_emotions_ini(text: str, source: str = "emotions.ini") -> EmotionTable:
    """Parse an iCub ``emotions.ini`` (``emotions N``, then ``E1 neu 02h 02h 08h 38h`` lines; ``**h`` = keep).

    Every malformed line is a ConfigError naming the line number and its content, so a robot's
    own file is either read as is or rejected with a reason.
    """
    declared: tuple[int, int] | None = None  # (count, line number)
    by_index: dict[int, tuple[str, Emotion]] = {}
    lines_of: dict[str, int] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("//", 1)[0].split("#", 1)[0].strip()
        if not line:
            continue
        where = f"{source} line {number}: {raw.strip()!r}"
        tokens = line.split()
        if tokens[0] == "emotions":
            if len(tokens) != 2 or not tokens[1].isdigit():
                raise ConfigError(f"{where}: expected 'emotions N' with N the number of expressions")
            if declared is not None:
                raise ConfigError(f"{where}: 'emotions' is given twice (first on line {declared[1]})")
            declared = (int(tokens[1]), number)
            continue
        index = _INDEX.fullmatch(tokens[0])
        if index is None:
            raise ConfigError(
                f"{where}: expected 'emotions N' or an entry 'E<index> <name> <L>h <R>h <M>h <S>h'"
            )
        if len(tokens) != 6:
            raise ConfigError(
                f"{where}: an entry has 6 fields 'E<index> <name> <L>h <R>h <M>h <S>h', "
                f"this one has {len(tokens)}"
            )
        name = tokens[1]
        if not _NAME.fullmatch(name):
            raise ConfigError(f"{where}: emotion name {name!r} must be letters, digits or '_'")
        codes: Emotion = {}
        for part, token in zip(PARTS, tokens[2:], strict=True):
            m = _INI_CODE.fullmatch(token)
            if m is None:
                raise ConfigError(
                    f"{where}: {part} code {token!r} must be two hex digits then 'h' (e.g. '0Bh'), or '**h'"
                )
            codes[part] = None if m.group(1) == "**" else int(m.group(1), 16)
        i = int(index.group(1))
        if i in by_index:
            raise ConfigError(f"{where}: index E{i} is used twice")
        if name in lines_of:
            raise ConfigError(f"{where}: emotion {name!r} is defined twice (first on line {lines_of[name]})")
        by_index[i] = (name, codes)
        lines_of[name] = number
    if declared is None:
        raise ConfigError(f"{source}: no 'emotions N' line (the number of facial expressions)")
    count, count_line = declared
    missing = [f"E{i}" for i in range(1, count + 1) if i not in by_index]
    if missing:
        raise ConfigError(
            f"{source} line {count_line}: 'emotions {count}' but {', '.join(missing)} "
            f"{'is' if len(missing) == 1 else 'are'} missing"
        )
    extra = sorted(i for i in by_index if i > count)
    if extra:
        log.warning("%s: entries %s lie beyond 'emotions %d'; loaded anyway", source, extra, count)
    return EmotionTable({name: codes for _, (name, codes) in sorted(by_index.items())}, source)


def load_emotions_ini(path: str | Path) -> EmotionTable:
    """Read a robot's own ``emotions.ini`` (see :func:`parse_emotions_ini`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except OSError as exc:
        raise ConfigError(f"cannot read emotions file {path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8/ASCII text: {exc}") from exc
    return parse_emotions_ini(text, str(path))


def load_emotions(source: str | Path | EmotionTable | None) -> EmotionTable:
    """The table for a driver option: None = bundled, a ``.toml`` path, any other path = emotions.ini."""
    if source is None:
        return default_emotions()
    if isinstance(source, EmotionTable):
        return source
    if Path(source).suffix.lower() == ".toml":
        return load_emotions_toml(source)
    return load_emotions_ini(source)
