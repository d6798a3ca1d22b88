"""Record, replay, inspect and report bus sessions as MCAP files (docs/DESIGN.md: ``ferhal.record``).

The modules that read or write MCAP need the ``record`` extra (``pip install 'ferhal[record]'``);
this package itself imports without it.
"""

from __future__ import annotations

from .format import CHANNEL_RETAINED, PROFILE, RAW_ENCODING, SCHEMA_ENCODING, SCHEMA_NAME, SessionError

__all__ = ["CHANNEL_RETAINED", "PROFILE", "RAW_ENCODING", "SCHEMA_ENCODING", "SCHEMA_NAME", "SessionError"]
