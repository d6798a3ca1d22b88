"""Follow one face across frames by box overlap, so smoothing sees one person, not whoever is largest now."""

from __future__ import annotations

from collections.abc import Sequence

from ferhal.errors import ConfigError

from .detect import Box

TRACKS = ("largest", "center")


def iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two (x, y, w, h) boxes; 0 when they do not touch."""
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    iw = min(ax + aw, bx + bw) - max(ax, bx)
    ih = min(ay + ah, by + bh) - max(ay, by)
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    return inter / (aw * ah + bw * bh - inter)


class FaceTracker:
    """Keeps following the face whose box best overlaps where the followed face is expected (its last box
    moved by its last step); picks a new face by ``policy`` (``largest`` or ``center``) at the start and
    after the followed face has been missing for more than ``max_missed`` frames."""

    def __init__(self, policy: str = "largest", min_iou: float = 0.2, max_missed: int = 5) -> None:
        if policy not in TRACKS:
            raise ConfigError(f"track={policy!r}: must be one of {', '.join(TRACKS)}")
        if not 0.0 < min_iou <= 1.0 or max_missed < 0:
            raise ConfigError(f"min_iou={min_iou}, max_missed={max_missed}: must be in (0, 1] and >= 0")
        self.policy = policy
        self.min_iou = min_iou
        self.max_missed = max_missed
        self.box: Box | None = None
        self._step = (0.0, 0.0)
        self._missed = 0
        self.new_track = False  # True after update() started following a different face

    def _choose(self, boxes: Sequence[Box], width: int, height: int) -> int:
        if self.policy == "center":
            cx, cy = width / 2, height / 2
            return min(
                range(len(boxes)),
                key=lambda i: (boxes[i][0] + boxes[i][2] / 2 - cx) ** 2 + (boxes[i][1] + boxes[i][3] / 2 - cy) ** 2,
            )
        return max(range(len(boxes)), key=lambda i: boxes[i][2] * boxes[i][3])

    def update(self, boxes: Sequence[Box], width: int, height: int) -> int | None:
        """The index in ``boxes`` of the followed face this frame, or None when it is not among them."""
        self.new_track = False
        if self.box is not None:
            dx, dy = self._step
            x, y, w, h = self.box
            expected = (x + dx * (self._missed + 1), y + dy * (self._missed + 1), w, h)
            scored = [(iou(expected, b), i) for i, b in enumerate(boxes)]
            best = max(scored, default=(0.0, -1))
            if best[0] >= self.min_iou:
                b = boxes[best[1]]
                n = self._missed + 1
                self._step = ((b[0] - x) / n, (b[1] - y) / n)
                self.box, self._missed = tuple(b), 0  # type: ignore[assignment]
                return best[1]
            self._missed += 1
            if self._missed <= self.max_missed:
                return None
            self.box = None  # lost: pick again below
        if not boxes:
            return None
        i = self._choose(boxes, width, height)
        self.box, self._step, self._missed, self.new_track = tuple(boxes[i]), (0.0, 0.0), 0, True  # type: ignore[assignment]
        return i

    def reset(self) -> None:
        """Forget the followed face."""
        self.box, self._step, self._missed, self.new_track = None, (0.0, 0.0), 0, False
