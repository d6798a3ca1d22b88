"""``ferhal-model eval``'s core: a folder of class folders -> accuracy, per-class recall, detection rate and a
confusion matrix, so a lab can check a model on its own people before a robot mirrors it."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ferhal.errors import ConfigError
from ferhal.protocol.categories import Expression

IMAGE_SUFFIXES = frozenset((".png", ".jpg", ".jpeg", ".bmp", ".webp", ".tif", ".tiff", ".pgm", ".ppm"))
NO_FACE = "no face"
CATEGORIES = [c.name.lower() for c in Expression]


def load_labels(extra: str | Path | None = None) -> dict[str, Expression]:
    """Folder name (lower case) -> category: the shipped table (eval_labels.toml), plus ``extra``'s."""
    texts = [resources.files("ferhal.fer").joinpath("eval_labels.toml").read_text("utf-8")]
    where = ["eval_labels.toml"]
    if extra is not None:
        try:
            texts.append(Path(extra).read_text(encoding="utf-8"))
        except OSError as exc:
            raise ConfigError(f"--labels {extra}: cannot be read ({exc.strerror})") from None
        where.append(str(extra))
    out: dict[str, Expression] = {}
    for text, name in zip(texts, where, strict=True):
        try:
            table = tomllib.loads(text).get("labels")
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{name}: not TOML ({exc})") from None
        if not isinstance(table, dict):
            raise ConfigError(f"{name}: needs a [labels] table of folder name = category")
        for folder, cat in table.items():
            if not isinstance(cat, str) or cat.strip().upper() not in Expression.__members__:
                raise ConfigError(
                    f"{name}: labels.{folder} = {cat!r}: must be one of {', '.join(CATEGORIES)}"
                )
            out[folder.strip().lower()] = Expression[cat.strip().upper()]
    return out


def collect(root: Path, labels: dict[str, Expression]) -> list[tuple[Path, Expression]]:
    """Every image under ``root``'s class folders with its category; a ConfigError for a folder name the
    table does not know (listing the known ones) or a folder without class folders."""
    if not root.is_dir():
        raise ConfigError(f"{root}: not a folder (expected a folder of class folders such as happy/, sad/)")
    items: list[tuple[Path, Expression]] = []
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        raise ConfigError(f"{root}: no class folders (expected e.g. {root}/happy/*.png, {root}/sad/*.png)")
    for folder in folders:
        cat = labels.get(folder.name.lower())
        if cat is None:
            raise ConfigError(
                f"{folder}: folder name {folder.name!r} is not a known class; known names: "
                f"{', '.join(sorted(labels))} (add yours with --labels FILE.toml)"
            )
        for p in sorted(folder.rglob("*")):
            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
                items.append((p, cat))
    return items


def place_in_frame(img: np.ndarray, size: tuple[int, int], fill: int = 96) -> np.ndarray:
    """``img`` centred in a ``size`` (w, h) camera frame at its own size, shrunk to fit if it is larger."""
    import cv2

    w, h = size
    ih, iw = img.shape[:2]
    s = min(1.0, w / iw, h / ih)
    if s < 1.0:
        img = cv2.resize(img, (max(1, round(iw * s)), max(1, round(ih * s))), interpolation=cv2.INTER_AREA)
        ih, iw = img.shape[:2]
    frame = np.full((h, w, 3), fill, np.uint8)
    y, x = (h - ih) // 2, (w - iw) // 2
    frame[y : y + ih, x : x + iw] = img if img.ndim == 3 else img[:, :, None]
    return frame


@dataclass
class Evaluation:
    """Counts per (true category, predicted category or no face); the figures are read from them."""

    never: list[str] = field(default_factory=list)  # categories the model can never output
    matrix: np.ndarray = field(default_factory=lambda: np.zeros((len(Expression), len(Expression) + 1), np.int64))
    unreadable: list[str] = field(default_factory=list)

    def add(self, truth: Expression, predicted: Expression | None) -> None:
        """One image: its true category and the runner's answer (None: no face found)."""
        self.matrix[int(truth), len(Expression) if predicted is None else int(predicted)] += 1

    @property
    def images(self) -> int:
        return int(self.matrix.sum())

    def summary(self) -> dict[str, Any]:
        """Accuracy (no face counts as wrong), accuracy on detected faces, per-class recall, mean recall over
        the classes present, detection rate, and the matrix."""
        m = self.matrix
        n = int(m.sum())
        correct = int(np.trace(m[:, : len(Expression)]))
        detected = n - int(m[:, -1].sum())
        present = [c for c in Expression if m[int(c)].sum() > 0]
        recall = {c.name.lower(): float(m[int(c), int(c)] / m[int(c)].sum()) for c in present}
        possible = [r for name, r in recall.items() if name not in self.never]
        return {
            "images": n,
            "accuracy": correct / n if n else 0.0,
            "accuracy_on_detected": correct / detected if detected else 0.0,
            "detection_rate": detected / n if n else 0.0,
            "recall": recall,
            "mean_recall": float(np.mean(list(recall.values()))) if recall else 0.0,
            "mean_recall_outputtable": float(np.mean(possible)) if possible else 0.0,
            "never_outputs": list(self.never),
            "rows": CATEGORIES,
            "columns": CATEGORIES + [NO_FACE],
            "matrix": m.tolist(),
            "unreadable": list(self.unreadable),
        }


def run_eval(
    items: Iterable[tuple[Path, Expression]],
    classify: Callable[[np.ndarray], Expression | None],
    never: list[str],
    frame: tuple[int, int] | None = None,
    progress: Callable[[], None] | None = None,
) -> Evaluation:
    """Read each image, place it in a frame if asked, classify it, count it; unreadable files are listed."""
    import cv2

    ev = Evaluation(never=list(never))
    for path, truth in items:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            ev.unreadable.append(str(path))
        else:
            if frame is not None:
                img = place_in_frame(img, frame)
            ev.add(truth, classify(img))
        if progress is not None:
            progress()
    return ev


def report(summary: dict[str, Any]) -> str:
    """The figures as readable lines (stdout of ``ferhal-model eval``)."""
    lines = [
        f"images              {summary['images']}",
        f"accuracy            {summary['accuracy']:.3f}  (an image without a detected face counts as wrong)",
        f"accuracy, detected  {summary['accuracy_on_detected']:.3f}",
        f"detection rate      {summary['detection_rate']:.3f}",
        f"mean recall         {summary['mean_recall']:.3f}  (over the {len(summary['recall'])} classes present)",
    ]
    for name, r in summary["recall"].items():
        note = "  (the model can never output it)" if name in summary["never_outputs"] else ""
        lines.append(f"  recall {name:<11} {r:.3f}{note}")
    if any(name in summary["never_outputs"] for name in summary["recall"]):
        lines.append(
            f"mean recall, classes the model can output  {summary['mean_recall_outputtable']:.3f}"
            f"  (it never outputs {', '.join(summary['never_outputs'])})"
        )
    if summary["unreadable"]:
        lines.append(f"unreadable          {len(summary['unreadable'])} files (listed in the JSON)")
    return "\n".join(lines)


def write_outputs(summary: dict[str, Any], out: Path) -> tuple[Path, Path]:
    """confusion.json and confusion.png in ``out`` (created)."""
    import cv2

    out.mkdir(parents=True, exist_ok=True)
    js = out / "confusion.json"
    js.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    png = out / "confusion.png"
    if not cv2.imwrite(str(png), confusion_image(summary)):
        raise ConfigError(f"{png}: OpenCV could not write the PNG")
    return js, png


def confusion_image(summary: dict[str, Any], cell: int = 56) -> np.ndarray:
    """The confusion matrix drawn as a BGR image: rows true classes present, columns predictions + no face,
    each cell shaded by its share of the row and labelled with its count."""
    import cv2

    m = np.asarray(summary["matrix"])
    rows = [i for i in range(m.shape[0]) if m[i].sum() > 0]
    cols = summary["columns"]
    left, top = 110, 90
    img = np.full((top + cell * len(rows) + 30, left + cell * len(cols) + 10, 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for j, name in enumerate(cols):  # staggered in two rows so long names do not run together
        cv2.putText(img, name, (left + j * cell + 2, top - 10 - 20 * (j % 2)), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "predicted ->", (left, 20), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "true", (8, 20), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for r, i in enumerate(rows):
        y = top + r * cell
        cv2.putText(img, summary["rows"][i][:10], (8, y + cell // 2 + 5), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        total = m[i].sum()
        for j in range(len(cols)):
            share = m[i, j] / total
            shade = int(255 - 200 * share)
            x = left + j * cell
            cv2.rectangle(img, (x, y), (x + cell - 2, y + cell - 2), (255, shade, shade), -1)
            colour = (255, 255, 255) if share > 0.6 else (0, 0, 0)
            cv2.putText(img, str(m[i, j]), (x + 8, y + cell // 2 + 5), font, 0.5, colour, 1, cv2.LINE_AA)
    cv2.putText(
        img,
        f"accuracy {summary['accuracy']:.3f}  mean recall {summary['mean_recall']:.3f}  "
        f"detection {summary['detection_rate']:.3f}",
        (8, img.shape[0] - 10),
        font,
        0.45,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    return img
