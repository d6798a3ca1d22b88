"""What a ferhal MCAP file holds: the names, encodings and metadata keys every part of ferhal.record agrees on."""

from __future__ import annotations

from importlib import resources

from ferhal.protocol.errors import FerhalError

#: the MCAP header's profile (a custom profile: none of the registry's fits a CBOR bus)
PROFILE = "ferhal"
#: the schema record: the packaged protocol/ferhal.cddl, encoding "cddl" (docs/DECISIONS: MCAP)
SCHEMA_NAME = "ferhal.v1"
SCHEMA_ENCODING = "cddl"
#: message encoding of protocol v1 payloads (MCAP registry: cbor)
MESSAGE_ENCODING = "cbor"
#: message encoding of payloads that are not protocol v1 messages ($SYS, foreign tools): bytes as they came
RAW_ENCODING = "application/octet-stream"
#: channel metadata key: "true" on the channel of messages the broker delivered with the retain flag
CHANNEL_RETAINED = "ferhal.retained"
#: file metadata record with the session's facts (broker, topics, tool version)
SESSION_METADATA = "ferhal.session"

#: a chunk may not claim to decompress to more than this (recorder chunks are ~1 MiB; a 16 MiB frame fits)
MAX_CHUNK_UNCOMPRESSED = 256 * 1024 * 1024


class SessionError(FerhalError):
    """An MCAP file that cannot be read (missing, not MCAP, truncated, corrupt); the text says where and why."""


def schema_bytes() -> bytes:
    """The CDDL schema shipped in the package (protocol/ferhal.cddl)."""
    return resources.files("ferhal.protocol").joinpath("ferhal.cddl").read_bytes()
