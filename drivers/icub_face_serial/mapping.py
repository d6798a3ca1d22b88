"""Category -> face: which emotion (on which parts) and which raw commands each Expression sends."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from ferhal.errors import ConfigError
from ferhal.protocol.categories import Expression

from .commands import PARTS, parse_command

_KEYS = {"emotion", "parts", "raw"}


@dataclass(frozen=True)
class FaceSpec:
    """One category's face: ``emotion`` on ``parts``, then ``raw`` part codes on top."""

    emotion: str | None = None
    parts: str = "LRMS"
    raw: Mapping[str, int] = field(default_factory=dict)


class FaceMapping(Mapping[Expression, FaceSpec]):
    """An Expression -> FaceSpec table covering all 8 categories; ``source`` names its origin."""

    def __init__(self, faces: Mapping[Expression, FaceSpec], source: str) -> None:
        missing = [e.name.lower() for e in Expression if e not in faces]
        if missing:
            raise ConfigError(f"{source}: no face for {', '.join(missing)}: every category needs one")
        self._faces = dict(faces)
        self.source = source

    def __getitem__(self, expression: Expression) -> FaceSpec:
        return self._faces[expression]

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self._faces)

    def __len__(self) -> int:
        return len(self._faces)

    def merged(self, overrides: Mapping[Expression, FaceSpec], source: str) -> FaceMapping:
        """A copy with the given categories replaced."""
        return FaceMapping({**self._faces, **overrides}, f"{self.source} + {source}")


def _spec_from_toml(name: str, entry: object, source: str) -> FaceSpec:
    where = f"{source}: [{name}]"
    if not isinstance(entry, dict):
        raise ConfigError(f"{where} must be a table with 'emotion', 'parts' and/or 'raw'")
    unknown = sorted(set(entry) - _KEYS)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}: allowed are emotion, parts, raw")
    emotion = entry.get("emotion")
    if emotion is not None and (not isinstance(emotion, str) or not emotion):
        raise ConfigError(f"{where}: emotion = {emotion!r} must be an emotion name such as 'hap'")
    parts = entry.get("parts", "LRMS")
    if (not isinstance(parts, str) or not parts or any(p not in PARTS for p in parts)
            or len(set(parts)) != len(parts)):
        raise ConfigError(f"{where}: parts = {parts!r} must be distinct letters from 'LRMS', e.g. 'LRM'")
    if "parts" in entry and emotion is None:
        raise ConfigError(f"{where}: parts = {parts!r} is given without an emotion to take them from")
    raw_list = entry.get("raw", [])
    if not isinstance(raw_list, list) or not all(isinstance(c, str) for c in raw_list):
        raise ConfigError(f"{where}: raw = {raw_list!r} must be a list of commands such as ['L04', 'M66']")
    raw: dict[str, int] = {}
    for i, text in enumerate(raw_list):
        cmd = parse_command(text, field=f"{where} raw[{i}]")
        if cmd.part in raw:
            raise ConfigError(f"{where}: raw sets part {cmd.part} twice ({raw_list!r}): one command per part")
        raw[cmd.part] = cmd.code
    if emotion is None and not raw:
        raise ConfigError(f"{where}: needs an 'emotion' or 'raw' commands (or both)")
    return FaceSpec(emotion=emotion, parts=parts if emotion is not None else "", raw=raw)


def faces_from_toml(data: Mapping[str, object], source: str) -> dict[Expression, FaceSpec]:
    """Parse ``[category]`` tables (category names in any case) into FaceSpecs."""
    faces: dict[Expression, FaceSpec] = {}
    for name, entry in data.items():
        try:
            expression = Expression[name.strip().upper()]
        except KeyError:
            choices = ", ".join(e.name.lower() for e in Expression)
            raise ConfigError(f"{source}: [{name}] is not a category: expected one of {choices}") from None
        faces[expression] = _spec_from_toml(name, entry, source)
    return faces


def default_mapping() -> FaceMapping:
    """The bundled mapping (the reference robot interface's, docs/HARDWARE.md §2)."""
    text = resources.files(__package__).joinpath("mapping.toml").read_text(encoding="utf-8")
    source = "the bundled mapping.toml"
    return FaceMapping(faces_from_toml(tomllib.loads(text), source), source)


def load_mapping(path: str | Path, base: FaceMapping | None = None) -> FaceMapping:
    """Read a user TOML file whose ``[category]`` tables replace those of ``base`` (default: bundled)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read mapping file {path}: {exc.strerror or exc}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    return (base or default_mapping()).merged(faces_from_toml(data, str(path)), str(path))


def resolve_mapping(source: str | Path | FaceMapping | None) -> FaceMapping:
    """The mapping for a driver option: None = bundled, a path = bundled overridden by that file."""
    if source is None:
        return default_mapping()
    if isinstance(source, FaceMapping):
        return source
    return load_mapping(source)
