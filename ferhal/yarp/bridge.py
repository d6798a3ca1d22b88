"""The YARP bridge's bottle (docs/YARP.md, "Bridge"): an ExpressionMessage as ``(emotion confidence (scores))``.

``emotion`` is the category's first three letters as a string (``neu hap sad sur fea dis ang con``),
``confidence`` a float64 in 0..1, ``scores`` a list of 8 float64 in category-code order. Messages
without a confidence are sent with 1.0, without scores with a one-hot list. The reverse accepts the
same bottle (and, more leniently, full category names, a vocab, ints, or no scores).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ferhal.protocol import ExpressionMessage, now_us
from ferhal.protocol.categories import Expression

from .bottle import BottleError, Item, Vocab

#: category -> the bridge's 3-letter name
NAMES: dict[Expression, str] = {e: e.name.lower()[:3] for e in Expression}
_BY_NAME = {v: k for k, v in NAMES.items()}


def to_bottle(msg: ExpressionMessage) -> list[Item]:
    """The bridge bottle for ``msg``."""
    confidence = 1.0 if msg.confidence is None else float(msg.confidence)
    scores: list[Item] = [float(s) for s in msg.scores] if msg.scores is not None else \
        [1.0 if e == msg.category else 0.0 for e in Expression]
    return [NAMES[msg.category], confidence, scores]


def _number(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
            or not 0.0 <= value <= 1.0:
        raise BottleError(f"bridge bottle: {what} {value!r} is not a number in 0..1")
    return float(value)


def from_bottle(bottle: Sequence[Item], source: str, seq: int) -> ExpressionMessage:
    """An ExpressionMessage from a bridge bottle; BottleError saying what is wrong otherwise."""
    if not bottle:
        raise BottleError("bridge bottle is empty: expected (emotion confidence (8 scores))")
    head = bottle[0]
    word = head.text if isinstance(head, Vocab) else head if isinstance(head, str) else None
    if word is None:
        raise BottleError(f"bridge bottle: emotion {head!r} is not a string such as hap")
    key = word.strip().lower()
    category = _BY_NAME.get(key) if len(key) == 3 else Expression.__members__.get(key.upper())
    if category is None:
        raise BottleError(f"bridge bottle: unknown emotion {word[:20]!r}: expected one of {' '.join(_BY_NAME)}")
    confidence = _number(bottle[1], "confidence") if len(bottle) > 1 else None
    scores = None
    if len(bottle) > 2:
        raw = bottle[2]
        if not isinstance(raw, list) or len(raw) != len(Expression):
            raise BottleError(f"bridge bottle: scores must be a list of {len(Expression)} numbers")
        scores = tuple(_number(x, "score") for x in raw)
    return ExpressionMessage(category=category, confidence=confidence, scores=scores, source=source, seq=seq,
                             stamp=now_us())


__all__ = ["NAMES", "from_bottle", "to_bottle"]
