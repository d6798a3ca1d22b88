"""Makes the broker test helpers importable (pytest --import-mode=importlib) and registers fixtures."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from broker_helpers import broker, ferhal_factory, paho_factory, raw_factory  # noqa: E402, F401
