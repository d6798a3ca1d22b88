"""Draw an iCub face-board state (eyebrow/mouth bit patterns, eyelid position) as an image or as text.

Pure functions of the state and the segment table in ``icub_face.toml`` (docs/HARDWARE.md §2's
meanings); no I/O except :func:`write_png`.
"""

from __future__ import annotations

import tomllib
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .files import replace_file


@cache
def layout() -> dict[str, Any]:
    """The parsed segment table (bundled ``icub_face.toml``)."""
    text = resources.files(__package__).joinpath("icub_face.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


def _bits(table: dict[str, Any]) -> list[tuple[int, dict[str, Any]]]:
    return sorted((int(key, 16), seg) for key, seg in table.items())


def box(part: str) -> tuple[int, int, int, int]:
    """Pixel box (x0, y0, x1, y1) of ``part`` (``L``, ``R`` or ``M``) in the rendered image."""
    x0, y0, x1, y1 = layout()["boxes"][part]
    return int(x0), int(y0), int(x1), int(y1)


def _to_px(part: str, points: list[list[float]], mirror: bool = False) -> np.ndarray:
    x0, y0, x1, y1 = box(part)
    pts = []
    for u, v in points:
        u = 1.0 - u if mirror else u
        pts.append((round(x0 + u * (x1 - x0)), round(y0 + v * (y1 - y0))))
    return np.array(pts, dtype=np.int32).reshape(-1, 1, 2)


def openness(eyelids: int | None) -> float | None:
    """Eyelid opening 0..1 from an S code (larger opens; ``open`` in the table is fully open)."""
    if eyelids is None:
        return None
    return max(0.0, min(1.0, eyelids / float(layout()["eyelids"]["open"])))


def render(left: int, right: int, mouth: int, eyelids: int | None) -> np.ndarray:
    """The face as a BGR image (H x W x 3, uint8): lit segments bright red, unlit ones dim."""
    cfg = layout()
    img_cfg = cfg["image"]
    img = np.zeros((int(img_cfg["height"]), int(img_cfg["width"]), 3), dtype=np.uint8)
    thick = int(img_cfg["thickness"])
    lit, dim = tuple(img_cfg["lit"]), tuple(img_cfg["dim"])
    # unlit first, lit on top, so a lit segment is never painted over by a dim one
    for want_lit in (False, True):
        for part, code in (("R", right), ("L", left)):
            for bit, seg in _bits(cfg["eyebrow"]):
                if bool(code & bit) == want_lit:
                    pts = _to_px(part, seg["points"], mirror=(part == "L"))
                    cv2.polylines(img, [pts], False, lit if want_lit else dim, thick, cv2.LINE_AA)
        for bit, seg in _bits(cfg["mouth"]):
            if bool(mouth & bit) != want_lit:
                continue
            colour = lit if want_lit else dim
            if "ellipse" in seg:
                cx, cy, rx, ry = seg["ellipse"]
                x0, y0, x1, y1 = box("M")
                centre = (round(x0 + cx * (x1 - x0)), round(y0 + cy * (y1 - y0)))
                axes = (round(rx * (x1 - x0)), round(ry * (y1 - y0)))
                cv2.ellipse(img, centre, axes, 0, 0, 360, colour, thick, cv2.LINE_AA)
            for segment in seg.get("segments", []):
                cv2.polylines(img, [_to_px("M", segment)], False, colour, thick, cv2.LINE_AA)
    opening = openness(eyelids)
    for key in ("eye_R", "eye_L"):
        cx, cy, r = (int(v) for v in cfg["boxes"][key])
        cv2.circle(img, (cx, cy), r, (200, 200, 200), 2, cv2.LINE_AA)
        cv2.circle(img, (cx, cy), r // 3, (200, 200, 200), -1, cv2.LINE_AA)
        if opening is not None and opening < 1.0:
            lid_bottom = round(cy - r + (1.0 - opening) * 2 * r)
            cv2.rectangle(img, (cx - r - 2, cy - r - 2), (cx + r + 2, lid_bottom), (90, 90, 90), -1)
    return img


def _overlay(rows: list[list[str]], row: int, art: str, offset: int = 0) -> None:
    for i, ch in enumerate(art):
        if ch != " ":
            rows[row][offset + i] = ch


def _mirror(art: str) -> str:
    return art[::-1].translate(str.maketrans("/\\()", "\\/)("))


def render_text(left: int, right: int, mouth: int, eyelids: int | None) -> str:
    """The face as a few lines of ASCII for a terminal (robot seen from the front)."""
    cfg = layout()
    width = 30
    brows = [[" "] * width for _ in range(4)]
    for bit, seg in _bits(cfg["eyebrow"]):
        if right & bit:
            _overlay(brows, seg["row"], seg["art"], 2)
        if left & bit:
            _overlay(brows, seg["row"], _mirror(seg["art"]), 20)
    opening = openness(eyelids)
    if opening is None:
        eye = "( ? )"
    else:
        eye = "( o )" if opening >= 0.75 else "(-o-)" if opening >= 0.4 else "(___)"
    eyes = " " * 3 + eye + " " * 12 + eye
    mouth_rows = [[" "] * width for _ in range(5)]
    for bit, seg in _bits(cfg["mouth"]):
        if not mouth & bit:
            continue
        if "rows" in seg:
            for i, art in enumerate(seg["rows"]):
                _overlay(mouth_rows, seg["row"] + i, art, 9)
        else:
            _overlay(mouth_rows, seg["row"], seg["art"], 9)
    eyelid_text = "??" if eyelids is None else f"{eyelids:02X}"
    lines = ["".join(r).rstrip() for r in brows] + [eyes, ""] + ["".join(r).rstrip() for r in mouth_rows]
    lines.append(f"L={left:02X} R={right:02X} M={mouth:02X} S={eyelid_text}")
    return "\n".join(lines)


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write ``image`` to ``path`` atomically (a viewer never sees a half-written file)."""
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"cannot encode PNG for {path}")
    replace_file(path, data.tobytes())  # a private temporary name, then os.replace: links are never followed
