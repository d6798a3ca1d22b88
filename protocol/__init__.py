"""ferhal protocol v1: message types, the CBOR codec and stream framing (docs/PROTOCOL.md).

This package imports nothing else of ferhal, so firmware tooling can use it alone.
"""

from .categories import Expression
from .codec import decode, encode
from .errors import FerhalError, FramingError, ProtocolError
from .framing import DEFAULT_MAX_MESSAGE, Deframer, cobs_decode, cobs_encode, crc16, frame, frame_bytes, unframe
from .messages import (
    Encoding,
    ExpressionMessage,
    FrameMessage,
    Kind,
    Message,
    State,
    StatusMessage,
    next_seq,
    now_us,
)
from .plain import from_plain, to_plain

__all__ = [
    "DEFAULT_MAX_MESSAGE",
    "Deframer",
    "Encoding",
    "Expression",
    "ExpressionMessage",
    "FerhalError",
    "FrameMessage",
    "FramingError",
    "Kind",
    "Message",
    "ProtocolError",
    "State",
    "StatusMessage",
    "cobs_decode",
    "cobs_encode",
    "crc16",
    "decode",
    "encode",
    "frame",
    "frame_bytes",
    "from_plain",
    "to_plain",
    "next_seq",
    "now_us",
    "unframe",
]
