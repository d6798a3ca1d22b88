"""Makes the multi-host helpers importable (pytest --import-mode=importlib) and sweeps namespaces a killed run left."""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

if os.geteuid() == 0:  # a run killed before its finalizers leaves ferhal-<pid>-* namespaces: remove them now
    from netns import sweep_stale  # noqa: E402

    sweep_stale()
