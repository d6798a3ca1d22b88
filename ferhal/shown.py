"""What a robot shows, on the bus: a retained expression on ``ferhal/shown/<robot>`` with keys 19/24/25.

Drivers report what they last sent with ``last_shown()`` (a :class:`Shown`); this module turns that
and the expression that caused it into the message (docs/PROTOCOL.md §1, "What a robot shows").
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Any

from ferhal.protocol import ExpressionMessage, next_seq, now_us
from ferhal.protocol.errors import FerhalError

log = logging.getLogger("ferhal.shown")

SHOWN_PREFIX = "ferhal/shown/"


@dataclass(frozen=True)
class Shown:
    """The device-level commands (as text, in the order sent) and the colour per LED group, if any."""

    commands: tuple[str, ...] = ()
    colours: dict[str, int] = field(default_factory=dict)


def shown_topic(robot: str) -> str:
    """``ferhal/shown/<robot>``."""
    return SHOWN_PREFIX + robot


def robot_name(topic: str, fallback: str) -> str:
    """The robot a driver node speaks for: the last level of its expression topic, or ``fallback`` for a pattern."""
    last = topic.rsplit("/", 1)[-1]
    return fallback if (not last or "+" in topic or "#" in topic) else last


def shown_message(robot: str, decision: ExpressionMessage, shown: Shown | None, *, seq: int = 0,
                  shown_at: int | None = None) -> ExpressionMessage:
    """The message for ``robot`` having shown ``decision``: its category and stamp, plus what the device got."""
    return ExpressionMessage(
        source=robot, seq=seq, stamp=decision.stamp, category=decision.category, raw=decision.raw,
        frame=decision.frame, commands=(shown.commands or None) if shown else None,
        colours=(shown.colours or None) if shown else None,
        shown_at=now_us() if shown_at is None else shown_at,
    )


class ShownPublisher:
    """Publishes, retained, what one robot's driver shows after each expression; never raises into the loop."""

    def __init__(self, bus: Any, robot: str) -> None:
        self.bus = bus
        self.robot = robot
        self.topic = shown_topic(robot)
        self._seq = 0
        self._lock = threading.Lock()

    def publish(self, decision: ExpressionMessage, driver: Any) -> bool:
        """Publish what ``driver`` reports it showed for ``decision``; False (logged) when that fails."""
        shown_at = now_us()
        try:
            hook = getattr(driver, "last_shown", None)
            shown = hook() if hook is not None else None
            with self._lock:  # seq advances only for a message that was built: no gaps for bad reports
                msg = shown_message(self.robot, decision, shown, seq=self._seq, shown_at=shown_at)
                self._seq = next_seq(self._seq)
            return bool(self.bus.publish(self.topic, msg, qos=0, retain=True))
        except (FerhalError, ValueError, TypeError) as exc:
            log.warning("cannot publish what %s shows: %s", self.robot, exc)
            return False
