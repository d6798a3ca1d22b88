"""Writing the mocks' pictures: through a private temporary file and ``os.replace``, never following a link."""

from __future__ import annotations

import os
from pathlib import Path

from ferhal.outdir import write_file


def replace_file(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (ferhal.outdir.write_file): a reader never sees half a file, and a
    link already at ``path`` (or anywhere a predictable temporary name would be) is replaced, never written through."""
    target = Path(path)
    return write_file(target.parent, target.name, data)
