"""Model descriptors: the TOML files in ferhal/fer/models/ that say what a converted model is."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from ferhal.errors import ModelError

from .metadata import PREFIX, ModelInfo


def _as_text(value: Any) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, list):
        return ",".join(str(v) for v in value)
    return str(value)


def load_descriptor(name_or_path: str, **overrides: Any) -> ModelInfo:
    """Read a descriptor (``"mini_xception"``, ``"esr9"`` or a .toml path) into a ModelInfo."""
    path = Path(name_or_path)
    try:
        if path.suffix == ".toml":
            text = path.read_text(encoding="utf-8")
        else:
            text = resources.files("ferhal.fer").joinpath("models", f"{name_or_path}.toml").read_text("utf-8")
        table = tomllib.loads(text)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ModelError(f"model descriptor {name_or_path!r}: {exc}") from None
    table.update(overrides)
    props = {PREFIX + k: _as_text(v) for k, v in table.items()}
    return ModelInfo.from_props(props, where=f"descriptor {name_or_path!r}")
