"""Access to protocol v1's test vectors (``protocol/vectors/*.json``) as shipped in the package.

Other implementations (the C codec, firmware) are tested against the same files; this module
reads them and builds the message a vector's plain data describes.
"""

from __future__ import annotations

import json
from importlib.resources import files
from typing import Any

from .plain import from_plain

__all__ = ["VECTOR_FILES", "from_plain", "load"]

VECTOR_FILES = ("valid.json", "accepted.json", "invalid.json", "streams.json", "extensions.json")


def load(name: str) -> list[dict[str, Any]]:
    """One vector file (e.g. ``"valid.json"``) as a list of dicts."""
    if name not in VECTOR_FILES:
        raise ValueError(f"unknown vector file {name!r}: expected one of {', '.join(VECTOR_FILES)}")
    text = (files("ferhal.protocol") / "vectors" / name).read_text(encoding="utf-8")
    return json.loads(text)  # type: ignore[no-any-return]
