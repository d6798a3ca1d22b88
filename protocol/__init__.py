"""ferhal protocol v1: message types, the CBOR codec and stream framing (PROTOCOL.md).

This package imports nothing else of ferhal, so firmware tooling can use it alone.
"""

from .categories import Expression
from .errors import FerhalError, FramingError, ProtocolError

__all__ = ["Expression", "FerhalError", "FramingError", "ProtocolError"]
