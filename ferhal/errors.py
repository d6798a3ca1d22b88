"""Errors above the protocol layer; all are FerhalError subclasses."""

from __future__ import annotations

from ferhal.protocol.errors import FerhalError


class ConfigError(FerhalError, ValueError):
    """A configuration file or option is invalid; the text names the file, field and rule."""


class DriverError(FerhalError):
    """A driver cannot open, write to, or talk to its device."""


class ModelError(FerhalError):
    """A FER model is missing, malformed, or lacks the metadata ferhal needs."""


class MissingExtraError(DriverError, ConfigError):
    """An optional extra is not installed (``pip install 'ferhal[EXTRA]'``): permanent, never retried."""
