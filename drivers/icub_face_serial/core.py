"""The pure core: Expression -> the exact 3-byte commands to send, sending only what changed.

No I/O here: :class:`FacePlanner` keeps what the board should show (``wanted``) and what it is
believed to show (``shown``), so the shell can send deltas, full refreshes and restores.
"""

from __future__ import annotations

from ferhal.errors import ConfigError
from ferhal.protocol.categories import Expression

from .commands import PARTS, Command, order
from .emotions import EmotionTable
from .mapping import FaceMapping


def face_codes(expression: Expression, mapping: FaceMapping, emotions: EmotionTable, *, eyelids: bool = True
               ) -> dict[str, int]:
    """The part codes ``expression`` sets (parts it leaves unchanged are absent)."""
    spec = mapping[expression]
    codes: dict[str, int] = {}
    if spec.emotion is not None:
        emotion = emotions[spec.emotion]
        for part in spec.parts:
            code = emotion[part]
            if code is not None:
                codes[part] = code
    codes.update(spec.raw)
    if not eyelids:
        codes.pop("S", None)
    return codes


def check_mapping(mapping: FaceMapping, emotions: EmotionTable) -> None:
    """Fail early (ConfigError) if the mapping names an emotion the table lacks."""
    for expression in Expression:
        name = mapping[expression].emotion
        if name is not None and name not in emotions:
            known = ", ".join(emotions) or "none"
            raise ConfigError(
                f"{mapping.source}: [{expression.name.lower()}] emotion = {name!r} is not in "
                f"{emotions.source}: known emotions are {known}"
            )


class FacePlanner:
    """Turns Expressions into command sequences (order L, R, M, S), tracking wanted and shown faces."""

    def __init__(self, mapping: FaceMapping, emotions: EmotionTable, *, eyelids: bool = True) -> None:
        check_mapping(mapping, emotions)
        self.mapping = mapping
        self.emotions = emotions
        self.eyelids = eyelids
        self._faces = {e: face_codes(e, mapping, emotions, eyelids=eyelids) for e in Expression}
        self.wanted: dict[str, int] = {}
        self.shown: dict[str, int] = {}

    def commands_for(self, expression: Expression | str | int) -> list[Command]:
        """Every command ``expression`` sends on a full write, in wire order."""
        return order(self._faces[Expression.parse(expression)])

    def plan(self, expression: Expression | str | int) -> list[Command]:
        """Make ``expression`` wanted; return the commands whose part code differs from what is shown."""
        codes = self._faces[Expression.parse(expression)]
        self.wanted.update(codes)
        return [c for c in order(codes) if self.shown.get(c.part) != c.code]

    def full(self) -> list[Command]:
        """The whole wanted face, for a refresh or a restore after reconnecting."""
        return order(self.wanted)

    def mark_shown(self, command: Command) -> None:
        """Record that ``command`` reached the line."""
        self.shown[command.part] = command.code

    def forget(self) -> None:
        """The board's state is unknown (device lost or re-plugged)."""
        self.shown.clear()


__all__ = ["PARTS", "Command", "FacePlanner", "check_mapping", "face_codes"]
