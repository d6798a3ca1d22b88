"""iCub face-board driver: Expression -> 3-byte ASCII commands on a 9600 7E1 serial line.

The pure core (:mod:`.commands`, :mod:`.emotions`, :mod:`.mapping`, :mod:`.core`) turns an
Expression into bytes and does no I/O; :mod:`.driver` is the serial shell; :mod:`.plugin` is the
``icub`` entry point of ``ferhal.open_driver`` and ``ferhal-drive``.
"""

from .commands import PARTS, Command, parse_command
from .core import FacePlanner, face_codes
from .driver import FAULT, OFFLINE, ONLINE, Backoff, IcubFaceDriver, open_icub_face
from .emotions import EmotionTable, default_emotions, load_emotions_ini, parse_emotions_ini
from .line import LineSettings, open_serial
from .mapping import FaceMapping, FaceSpec, default_mapping, load_mapping
from .plugin import IcubFacePlugin

__all__ = [
    "FAULT",
    "OFFLINE",
    "ONLINE",
    "PARTS",
    "Backoff",
    "Command",
    "EmotionTable",
    "FaceMapping",
    "FacePlanner",
    "FaceSpec",
    "IcubFaceDriver",
    "IcubFacePlugin",
    "LineSettings",
    "default_emotions",
    "default_mapping",
    "face_codes",
    "load_emotions_ini",
    "load_mapping",
    "open_icub_face",
    "open_serial",
    "parse_command",
    "parse_emotions_ini",
]
