"""Protocol v1 message types: immutable, validated on construction, floats held as the wire's float16.

A message object is always one that encodes: constructing it checks every field against
docs/PROTOCOL.md and rounds real values to binary16, so ``decode(encode(m)) == m``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from numbers import Real
from typing import Any, ClassVar

from .categories import Expression
from .cbor import UINT64_MAX, round_half
from .enums import ReadableIntEnum
from .errors import ProtocolError

SEQ_LIMIT = 1 << 32
MAX_DIMENSION = 16384
MAX_DETAIL_BYTES = 256
#: "what a robot shows" (keys 19, 24, 25): at most this many commands / LED groups, names and commands this long
MAX_SHOWN_ITEMS = 16
MAX_COMMAND_BYTES = 64
MAX_GROUP_BYTES = 32
MAX_COLOUR = 0xFFFFFF
_SOURCE_RE = re.compile(rb"[a-z0-9_.\-]{1,32}")


class Kind(ReadableIntEnum):
    """Message kinds (key 0)."""

    EXPRESSION = 1
    FRAME = 2
    STATUS = 3


class Encoding(ReadableIntEnum):
    """Frame image encodings (key 22)."""

    JPEG = 0
    PNG = 1
    BGR8 = 2
    RGB8 = 3
    MONO8 = 4

    @property
    def channels(self) -> int:
        """Bytes per pixel of a raw encoding; 0 for compressed ones."""
        return _CHANNELS[self]

    @property
    def is_raw(self) -> bool:
        """True for encodings whose data is exactly width × height × channels bytes."""
        return _CHANNELS[self] > 0


_CHANNELS = {Encoding.JPEG: 0, Encoding.PNG: 0, Encoding.BGR8: 3, Encoding.RGB8: 3, Encoding.MONO8: 1}


class State(ReadableIntEnum):
    """Node states (key 30)."""

    OFFLINE = 0
    ONLINE = 1
    FAULT = 2


def now_us() -> int:
    """The current time in microseconds since the Unix epoch (the ``stamp`` unit)."""
    return time.time_ns() // 1000


def next_seq(seq: int) -> int:
    """The sequence number after ``seq``: +1, wrapping to 0 at 2**32."""
    return (seq + 1) % SEQ_LIMIT


_EXPRESSIONS = tuple(Expression)

# --------------------------------------------------------------------------- field checks

def _where(key: int, name: str) -> str:
    return f"key {key} ({name})"


def check_uint(key: int, name: str, v: Any, lo: int = 0, hi: int = UINT64_MAX) -> int:
    """``v`` as an int in lo..hi, or a ProtocolError naming the key, the value and the rule."""
    if type(v) is int and lo <= v <= hi:
        return v
    if isinstance(v, bool) or not isinstance(v, int):
        if hasattr(v, "__index__") and not isinstance(v, bool | float):
            v = v.__index__()
        else:
            raise ProtocolError(f"{_where(key, name)} = {v!r}: must be an unsigned integer")
    if not lo <= v <= hi:
        raise ProtocolError(f"{_where(key, name)} = {v!r}: must be in {lo}..{hi}")
    return int(v)


def check_real(key: int, name: str, v: Any, lo: float, hi: float) -> float:
    """``v`` rounded to float16 and checked to lie in lo..hi (NaN and infinities are out of range)."""
    if type(v) is float and lo <= v <= hi:
        return round_half(v)
    if isinstance(v, bool) or not isinstance(v, Real):
        raise ProtocolError(f"{_where(key, name)} = {v!r}: must be a real number")
    x = float(v)
    if math.isnan(x) or not lo <= x <= hi:
        raise ProtocolError(f"{_where(key, name)} = {v!r}: must be in {lo:g}..{hi:g}")
    return round_half(x)


def _check_seq_of(key: int, name: str, v: Any, n: int) -> list[Any]:
    if isinstance(v, str | bytes | bytearray) or not isinstance(v, Iterable):
        raise ProtocolError(f"{_where(key, name)} = {v!r}: must be an array of {n} items")
    items = list(v)
    if len(items) != n:
        raise ProtocolError(f"{_where(key, name)} has {len(items)} items: must have exactly {n}")
    return items


_GOOD_SOURCES: set[str] = set()


def check_source(v: Any) -> str:
    """A source name: 1..32 bytes of ``[a-z0-9_.-]`` (valid names are remembered, a few hundred at most)."""
    if not isinstance(v, str):  # first: an array or map from the wire is unhashable
        raise ProtocolError(f"key 3 (source) = {v!r}: must be a text string")
    if v in _GOOD_SOURCES:
        return v
    if _SOURCE_RE.fullmatch(v.encode("utf-8", "surrogatepass")) is None:
        raise ProtocolError(f"key 3 (source) = {v!r}: must be 1..32 characters of [a-z0-9_.-]")
    if len(_GOOD_SOURCES) < 512:
        _GOOD_SOURCES.add(v)
    return v


# --------------------------------------------------------------------------- messages

@dataclass(frozen=True, kw_only=True, slots=True)
class _Message:
    """Fields every message has (docs/PROTOCOL.md §1, common keys)."""

    kind: ClassVar[Kind]

    source: str = "ferhal"
    seq: int = 0
    stamp: int = field(default_factory=now_us)

    def _check_common(self) -> None:
        if type(self.source) is not str or self.source not in _GOOD_SOURCES:
            check_source(self.source)
        seq, stamp = self.seq, self.stamp
        if not (type(seq) is int and 0 <= seq < SEQ_LIMIT):
            object.__setattr__(self, "seq", check_uint(1, "seq", seq, 0, SEQ_LIMIT - 1))
        if not (type(stamp) is int and 0 <= stamp <= UINT64_MAX):
            object.__setattr__(self, "stamp", check_uint(2, "stamp", stamp))

    def replace(self, **changes: Any) -> Any:
        """A copy with ``changes`` applied, validated like a new message."""
        return dataclasses.replace(self, **changes)  # type: ignore[misc]


@dataclass(frozen=True, kw_only=True, slots=True)
class ExpressionMessage(_Message):
    """A recognised facial expression (kind 1)."""

    kind: ClassVar[Kind] = Kind.EXPRESSION

    category: Expression
    confidence: float | None = None
    votes: tuple[int, ...] | None = None
    scores: tuple[float, ...] | None = None
    valence: float | None = None
    arousal: float | None = None
    face: tuple[int, int, int, int] | None = None
    frame: int | None = None
    raw: Expression | None = None
    commands: tuple[str, ...] | None = None
    #: given as a mapping or (group, colour) pairs; held as pairs sorted by group
    colours: tuple[tuple[str, int], ...] | Mapping[str, int] | None = None
    shown_at: int | None = None

    def __post_init__(self) -> None:
        self._check_common()
        s = object.__setattr__
        c = self.category
        if type(c) is int and 0 <= c <= 7:
            s(self, "category", _EXPRESSIONS[c])
        elif type(c) is not Expression:
            s(self, "category", _EXPRESSIONS[check_uint(10, "category", c, 0, 7)])
        if self.confidence is not None:
            s(self, "confidence", check_real(11, "confidence", self.confidence, 0.0, 1.0))
        if self.votes is not None:
            items = _check_seq_of(12, "votes", self.votes, 8)
            s(self, "votes", tuple(check_uint(12, "votes", x) for x in items))
        if self.scores is not None:
            items = _check_seq_of(13, "scores", self.scores, 8)
            s(self, "scores", tuple(check_real(13, "scores", x, 0.0, 1.0) for x in items))
        if self.valence is not None:
            s(self, "valence", check_real(14, "valence", self.valence, -1.0, 1.0))
        if self.arousal is not None:
            s(self, "arousal", check_real(15, "arousal", self.arousal, 0.0, 1.0))
        if self.face is not None:
            items = _check_seq_of(16, "face", self.face, 4)
            s(self, "face", tuple(check_uint(16, "face", x) for x in items))
        if self.frame is not None:
            s(self, "frame", check_uint(17, "frame", self.frame))
        if self.raw is not None:
            s(self, "raw", _EXPRESSIONS[check_uint(18, "raw", self.raw, 0, 7)])
        if self.commands is not None:
            s(self, "commands", _check_commands(self.commands))
        if self.colours is not None:
            s(self, "colours", _check_colours(self.colours))
        if self.shown_at is not None:
            s(self, "shown_at", check_uint(25, "shown_at", self.shown_at))

    @property
    def colour_map(self) -> dict[str, int]:
        """``colours`` as a dict (empty when absent)."""
        return dict(self.colours or ())


def _check_text(key: int, name: str, v: Any, limit: int) -> str:
    if not isinstance(v, str):
        raise ProtocolError(f"{_where(key, name)} item {v!r}: must be a text string")
    try:
        n = len(v.encode("utf-8"))
    except UnicodeEncodeError:
        raise ProtocolError(f"{_where(key, name)} item {v!r}: must be valid Unicode text") from None
    if not 1 <= n <= limit:
        raise ProtocolError(f"{_where(key, name)} item {v!r} is {n} bytes: must be 1..{limit}")
    return v


def _check_commands(v: Any) -> tuple[str, ...]:
    """Key 19: 1..16 device commands as text, each 1..64 UTF-8 bytes, in the order they were sent."""
    if isinstance(v, str | bytes | bytearray) or not isinstance(v, Iterable):
        raise ProtocolError(f"key 19 (commands) = {v!r}: must be an array of text strings")
    items = list(v)
    if not 1 <= len(items) <= MAX_SHOWN_ITEMS:
        raise ProtocolError(f"key 19 (commands) has {len(items)} items: must have 1..{MAX_SHOWN_ITEMS}")
    return tuple(_check_text(19, "commands", x, MAX_COMMAND_BYTES) for x in items)


def _check_colours(v: Any) -> tuple[tuple[str, int], ...]:
    """Key 24: 1..16 LED groups (name of 1..32 bytes) -> colour 0x00RRGGBB, held sorted by name."""
    if isinstance(v, Mapping):
        pairs = list(v.items())
    elif isinstance(v, str | bytes | bytearray) or not isinstance(v, Iterable):
        raise ProtocolError(f"key 24 (colours) = {v!r}: must be a map of group name to colour")
    else:
        pairs = [tuple(p) for p in v]
    if not 1 <= len(pairs) <= MAX_SHOWN_ITEMS:
        raise ProtocolError(f"key 24 (colours) has {len(pairs)} groups: must have 1..{MAX_SHOWN_ITEMS}")
    out: dict[str, int] = {}
    for pair in pairs:
        if len(pair) != 2:
            raise ProtocolError(f"key 24 (colours) item {pair!r}: must be a (group, colour) pair")
        name = _check_text(24, "colours", pair[0], MAX_GROUP_BYTES)
        if name in out:
            raise ProtocolError(f"key 24 (colours) names group {name!r} twice")
        out[name] = check_uint(24, "colours", pair[1], 0, MAX_COLOUR)
    return tuple(sorted(out.items()))


@dataclass(frozen=True, kw_only=True, slots=True)
class FrameMessage(_Message):
    """One camera image (kind 2); raw encodings carry exactly width × height × channels bytes."""

    kind: ClassVar[Kind] = Kind.FRAME

    width: int
    height: int
    encoding: Encoding
    data: bytes = field(repr=False)

    def __post_init__(self) -> None:
        self._check_common()
        s = object.__setattr__
        s(self, "width", check_uint(20, "width", self.width, 1, MAX_DIMENSION))
        s(self, "height", check_uint(21, "height", self.height, 1, MAX_DIMENSION))
        s(self, "encoding", Encoding(check_uint(22, "encoding", self.encoding, 0, len(Encoding) - 1)))
        data = self.data
        if not isinstance(data, bytes):
            if isinstance(data, bytearray | memoryview):
                data = bytes(data)
                s(self, "data", data)
            else:
                raise ProtocolError(f"key 23 (data) = {type(data).__name__}: must be a byte string")
        ch = self.encoding.channels
        if ch:
            expected = self.width * self.height * ch
            if len(data) != expected:
                raise ProtocolError(
                    f"key 23 (data) has {len(data)} bytes: {self.encoding.name.lower()} "
                    f"{self.width}x{self.height} needs exactly {expected}"
                )
        elif not data:
            raise ProtocolError(f"key 23 (data) is empty: a {self.encoding.name.lower()} frame needs image bytes")

    def __repr__(self) -> str:
        return (
            f"FrameMessage(source={self.source!r}, seq={self.seq}, stamp={self.stamp}, width={self.width}, "
            f"height={self.height}, encoding={self.encoding.name}, data=<{len(self.data)} bytes>)"
        )


@dataclass(frozen=True, kw_only=True, slots=True)
class StatusMessage(_Message):
    """A node's state (kind 3), published retained on ``ferhal/status/<node>``."""

    kind: ClassVar[Kind] = Kind.STATUS

    state: State
    detail: str | None = None

    def __post_init__(self) -> None:
        self._check_common()
        object.__setattr__(self, "state", State(check_uint(30, "state", self.state, 0, 2)))
        if self.detail is not None:
            if not isinstance(self.detail, str):
                raise ProtocolError(f"key 31 (detail) = {self.detail!r}: must be a text string")
            try:
                n = len(self.detail.encode("utf-8"))
            except UnicodeEncodeError:
                raise ProtocolError(f"key 31 (detail) = {self.detail!r}: must be valid Unicode text") from None
            if n > MAX_DETAIL_BYTES:
                raise ProtocolError(f"key 31 (detail) is {n} bytes: must be at most {MAX_DETAIL_BYTES}")


Message = ExpressionMessage | FrameMessage | StatusMessage
