"""The expression manager: the mirrored application that routes the model's output to the robots.

Each node whose topology gives it a ``manager`` runs one instance in its own role. The
publisher's instance takes the FER output, applies the reference robot-side filter (the mode of
the last N = 6 categories if it occurs at least 3 times, else Neutral; docs/HARDWARE.md §1) and, only
when the smoothed category changes, *decides*: the decision is a mirrored result, received by
every other instance. Each instance then publishes the decision to its own output topics
(retained, so a driver that restarts shows the current expression at once).

The decision is retained on the mirror topic and also re-published every ``repeat`` seconds (like
the node status heartbeat): on a broker whose retained message does not reach every subscriber
(a RabbitMQ cluster keeps it on the node that received it), an instance that starts later still
learns the current decision within one period. Receiving instances emit a decision once, not
again for each repetition.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Any

from ferhal.errors import ConfigError
from ferhal.protocol import Expression, ExpressionMessage, next_seq

from .mirror import Mirror, mirrored

log = logging.getLogger(__name__)

#: seconds between re-publications of the current decision (0: never; docs/DESIGN.md, RabbitMQ)
REPEAT_S = 5.0


class ExpressionManager:
    """One mirrored instance of the manager; ``run(stop)`` serves until ``stop`` is set."""

    def __init__(
        self,
        bus: Any,
        role: str,
        *,
        input: str = "ferhal/expressions/esr9",
        outputs: list[str] | None = None,
        window: int = 6,
        min_count: int = 3,
        fallback: Expression | str = Expression.NEUTRAL,
        publisher: str | None = None,
        namespace: str = "ferhal/mirror/manager",
        repeat: float = REPEAT_S,
    ) -> None:
        from ferhal.fer.smoothing import ModeFilter

        self.bus = bus
        self.role = role
        self.input = input
        self.outputs = list(outputs if outputs is not None else [])
        self.mirror = Mirror(bus, role, namespace=namespace, publishers={"decide": publisher or role})
        self.filter = ModeFilter(window, min_count, Expression.parse(fallback))
        self._current: Expression | None = None
        self._seq = 0
        if not 0 <= repeat < float("inf"):
            raise ConfigError(f"manager repeat {repeat!r} must be a number of seconds >= 0 (0: never)")
        self.repeat = float(repeat)
        self._last: ExpressionMessage | None = None  # the publisher's current decision, re-published
        self._next_repeat = 0.0
        self._emitted: tuple[object, ...] | None = None  # a receiver's last emitted decision, not emitted twice
        self.stats: Counter[str] = Counter()
        #: set once this instance is subscribed (to the input, or to the mirrored decisions)
        self.ready = threading.Event()

    @property
    def computes(self) -> bool:
        """True on the publisher's instance."""
        return self.mirror.computes("decide", None)

    @mirrored(retain=True)  # a robot host that reboots gets the current decision, not the one before it went away
    def decide(self, msg: ExpressionMessage) -> ExpressionMessage | None:
        """Smooth one model output; a decision only when the smoothed category changes."""
        smoothed = self.filter.update(msg.raw if msg.raw is not None else msg.category)
        if smoothed == self._current:
            return None
        self._current = smoothed
        self._seq = next_seq(self._seq)
        return ExpressionMessage(
            category=smoothed,
            raw=msg.raw if msg.raw is not None else msg.category,
            confidence=msg.confidence,
            face=msg.face,
            frame=msg.frame,
            stamp=msg.stamp,  # the capture stamp travels on, for end-to-end latency
            source=self.role,
            seq=self._seq,
        )

    def emit(self, decision: ExpressionMessage) -> None:
        """Publish a decision to this instance's robot topics."""
        for topic in self.outputs:
            self.bus.publish(topic, decision, qos=1, retain=True)
        self.stats["emitted"] += 1
        log.info("%s: %s -> %s", self.role, decision.category.label, ", ".join(self.outputs) or "(no outputs)")

    def run(self, stop: threading.Event) -> None:
        """Serve: compute (publisher) or receive (others) decisions until ``stop`` is set."""
        if self.computes:
            stream = self.bus.messages(self.input)
            self.ready.set()
            try:
                while not stop.is_set():
                    item = stream.get(timeout=0.25)
                    self._repeat_due()
                    if item is None:
                        continue
                    _topic, msg = item
                    if not isinstance(msg, ExpressionMessage):
                        self.stats["ignored"] += 1
                        continue
                    decision = self.decide(msg)
                    if decision is not None:
                        self._last, self._next_repeat = decision, time.monotonic() + self.repeat
                        self.emit(decision)
            finally:
                stream.close()
        else:
            self.mirror.listen("decide")
            self.ready.set()
            while not stop.is_set():
                decision = self.decide(timeout=0.25)  # type: ignore[call-arg]  # receiving: no argument
                if decision is None:
                    continue
                key = (decision.source, decision.seq, decision.category, decision.stamp)
                if key == self._emitted:  # a repetition of what this instance already emitted
                    self.stats["repeats_seen"] += 1
                    continue
                self._emitted = key
                self.emit(decision)
        self.mirror.close()

    def _repeat_due(self) -> None:
        """On the publisher: re-publish the current decision (retained) when a repeat period has passed."""
        if self.repeat and self._last is not None and time.monotonic() >= self._next_repeat:
            self.mirror.publish("decide", self._last, retain=True)
            self._next_repeat = time.monotonic() + self.repeat
            self.stats["repeated"] += 1
