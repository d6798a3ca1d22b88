"""The pure core of the YARP face driver: Expression -> emotionInterface RPCs or raw-port strings.

The category mapping is the serial driver's (:mod:`ferhal.drivers.icub_face_serial.mapping`) and so
is the emotion table; this module only decides, per part, what changed and how to say it on YARP:
``set all NAME`` when all four parts take one emotion, ``set leb|reb|mou|eli NAME`` per part,
``set raw L04`` for raw codes (or for everything with ``commands = "raw"``), or one-string bottles
(``L02``) for a face raw port. No I/O here.
"""

from __future__ import annotations

from dataclasses import dataclass

from ferhal.drivers.icub_face_serial.commands import PARTS, Command
from ferhal.drivers.icub_face_serial.emotions import EmotionTable
from ferhal.drivers.icub_face_serial.mapping import FaceMapping
from ferhal.errors import ConfigError
from ferhal.protocol.categories import Expression

#: emotionInterface's part names (docs/YARP.md, "emotionInterface")
PART_NAMES = {"L": "leb", "R": "reb", "M": "mou", "S": "eli"}
#: commands that stop emotionInterface: never sent
FORBIDDEN = frozenset({"quit", "exit", "bye"})
MODES = ("emotions", "raw")
COMMANDS = ("names", "raw")


@dataclass(frozen=True)
class Target:
    """What one part should show: an emotion by name (``code`` known when ferhal's table has it), or a code."""

    part: str
    emotion: str | None
    code: int | None

    @property
    def key(self) -> object:
        """What dedup compares: the code when known, else the emotion's name."""
        return self.code if self.code is not None else ("emotion", self.emotion)

    @property
    def text(self) -> str:
        """The raw command (``L02``); only for targets with a code."""
        assert self.code is not None
        return Command(self.part, self.code).text


class YarpFacePlan:
    """Tracks the wanted and the shown face per part and turns changes into YARP messages."""

    def __init__(self, mapping: FaceMapping, emotions: EmotionTable, *, mode: str = "emotions",
                 commands: str = "names", eyelids: bool = True) -> None:
        if mode not in MODES:
            raise ConfigError(f"mode = {mode!r}: must be one of {', '.join(MODES)}")
        if commands not in COMMANDS:
            raise ConfigError(f"commands = {commands!r}: must be one of {', '.join(COMMANDS)}")
        self.mode, self.commands, self.eyelids = mode, commands, eyelids
        self.mapping, self.emotions = mapping, emotions
        self.faces = {e: self._targets(e) for e in Expression}
        #: emotion names the mapping uses that ferhal's table does not know (sent by name only)
        self.unknown = sorted({t.emotion for ts in self.faces.values() for t in ts
                               if t.code is None and t.emotion is not None})
        if self.unknown and (mode == "raw" or commands == "raw"):
            raise ConfigError(
                f"{mapping.source}: emotion(s) {', '.join(self.unknown)} are not in {emotions.source}: "
                "raw codes need them there (or use mode = emotions with commands = names)"
            )
        self.wanted: dict[str, Target] = {}
        self.shown: dict[str, Target] = {}

    def _targets(self, expression: Expression) -> list[Target]:
        spec = self.mapping[expression]
        out: dict[str, Target] = {}
        if spec.emotion is not None:
            known = spec.emotion in self.emotions
            row = self.emotions[spec.emotion] if known else {}
            for part in spec.parts:
                if not known:
                    out[part] = Target(part, spec.emotion, None)
                elif row[part] is not None:
                    out[part] = Target(part, spec.emotion, row[part])
        for part, code in spec.raw.items():
            out[part] = Target(part, None, code)
        if not self.eyelids:
            out.pop("S", None)
        return [out[p] for p in PARTS if p in out]

    def plan(self, expression: Expression | str | int) -> list[Target]:
        """Make ``expression`` wanted; the targets whose part differs from what is shown (wire order)."""
        targets = self.faces[Expression.parse(expression)]
        for t in targets:
            self.wanted[t.part] = t
        return [t for t in targets if self.shown.get(t.part, None) is None or self.shown[t.part].key != t.key]

    def full(self) -> list[Target]:
        """The whole wanted face (after a reconnect)."""
        return [self.wanted[p] for p in PARTS if p in self.wanted]

    def mark_shown(self, targets: list[Target]) -> None:
        for t in targets:
            self.shown[t.part] = t

    def forget(self) -> None:
        """The face's state is unknown (the port was lost)."""
        self.shown.clear()

    def messages(self, targets: list[Target]) -> list[tuple[list[str], list[Target]]]:
        """The bottles to send for ``targets``, each with the targets it makes shown."""
        if self.mode == "raw":
            return [([t.text], [t]) for t in targets]
        out: list[tuple[list[str], list[Target]]] = []
        named = [t for t in targets if t.emotion is not None and self.commands == "names"]
        if len(named) == len(PARTS) and len({t.emotion for t in named}) == 1:
            out.append((["set", "all", named[0].emotion or ""], named))
            rest = [t for t in targets if t not in named]
        else:
            rest = targets
        for t in rest:
            if t.emotion is not None and self.commands == "names":
                out.append((["set", PART_NAMES[t.part], t.emotion], [t]))
            else:
                out.append((["set", "raw", t.text], [t]))
        for bottle, _ in out:
            if bottle and bottle[0] in FORBIDDEN:  # pragma: no cover - no plan can produce one
                raise ConfigError(f"refusing to send {bottle[0]!r}: it stops emotionInterface")
        return out


__all__ = ["COMMANDS", "FORBIDDEN", "MODES", "PART_NAMES", "Target", "YarpFacePlan"]
