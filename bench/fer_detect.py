"""FER runner accuracy: face detection rate and runner-vs-model agreement on test frames built from the bundled
photographs, YuNet beside Haar (and the old pixel crop beside the proportional one) in the same run.

Test frames (320x240 and 640x480): each photograph scaled so its face is S px high (S from 48 up), turned by a
small angle about the face, and placed in the frame (the photo's own surroundings around it, grey beyond):
  sizes x positions (centre, four corners), upright;  sizes x rotations (-20..20 deg);  sizes x lighting (dark,
  bright, low contrast, side light);  two faces side by side;  faces touching the frame edge and a quarter cut
  off;  frames with no face (the photos' face-free parts, noise, blank, a gradient).
A face counts as found when a detection's centre lies inside its true box (the true box is YuNet's box on the
full-size photograph, moved with the face). Agreement: on each frame whose face the model alone gets right
(the model on the true box of the frame, cut with the model's own crop = its training preprocessing of that
face), does the runner (detector + crop + model) give the same category? A missed face counts as disagreement.

    python bench/fer_detect.py [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from importlib import resources

import cv2
import numpy as np

from ferhal import Expression
from ferhal.fer import DetectorConfig, FaceDetector, Recognizer

# the faces in the full-size photographs (YuNet at full size) and their labels (ferhal/data/faces/ATTRIBUTION.md)
PHOTOS = {
    "astronaut.png": ((178, 63, 90, 113), Expression.HAPPY),
    "grace_hopper.jpg": ((183, 120, 170, 213), Expression.NEUTRAL),
}
GREY = 96


@dataclasses.dataclass
class Case:
    """One test frame and the faces it holds (true boxes, labels)."""

    group: str
    frame: np.ndarray
    faces: list[tuple[tuple[int, int, int, int], Expression]]
    partial: bool = False  # a face partly outside the frame (reported apart from the frontal goal)


def load_photos() -> dict[str, np.ndarray]:
    root = resources.files("ferhal").joinpath("data", "faces")
    return {n: cv2.imread(str(root.joinpath(n))) for n in PHOTOS}


def light(img: np.ndarray, kind: str) -> np.ndarray:
    f = img.astype(np.float32)
    if kind == "dark":
        f = f * 0.35
    elif kind == "bright":
        f = 255 * (f / 255) ** 0.5
    elif kind == "low-contrast":
        f = (f - f.mean()) * 0.45 + f.mean()
    elif kind == "side-light":
        ramp = np.linspace(0.25, 1.2, img.shape[1], dtype=np.float32)[None, :, None]
        f = f * ramp
    return np.clip(f, 0, 255).astype(np.uint8)


def put(frame: np.ndarray, photo: np.ndarray, box, size: int, centre, angle: float = 0.0, head: float = 0.0):
    """Warp ``photo`` into ``frame`` so its face (``box``) is ``size`` px high, centred at ``centre``, turned by
    ``angle`` degrees (only the head, the box grown by ``head`` of its side, if ``head``); returns the face's
    true box in the frame."""
    x, y, w, h = box
    if head:
        keep = np.zeros(photo.shape[:2], np.uint8)
        gx, gy = round(w * head), round(h * head)
        keep[max(0, y - gy) : y + h + gy, max(0, x - gx) : x + w + gx] = 255
    else:
        keep = np.full(photo.shape[:2], 255, np.uint8)
    k = size / h
    cx, cy = x + w / 2, y + h / 2
    m = cv2.getRotationMatrix2D((cx, cy), angle, k)
    m[:, 2] += np.array(centre) - np.array([cx, cy])
    H, W = frame.shape[:2]
    mask = cv2.warpAffine(keep, m, (W, H), flags=cv2.INTER_NEAREST)
    warped = cv2.warpAffine(photo, m, (W, H), flags=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR)
    frame[mask > 0] = warped[mask > 0]
    bw, bh = w * k, h * k
    return (round(centre[0] - bw / 2), round(centre[1] - bh / 2), round(bw), round(bh))


def build_cases(size: tuple[int, int], quick: bool = False) -> list[Case]:
    W, H = size
    photos = load_photos()
    sizes = [s for s in (48, 64, 96, 128, 160, 200) if s <= H * 0.8]
    if quick:
        sizes = sizes[::2]
    cases: list[Case] = []

    def blank():
        return np.full((H, W, 3), GREY, np.uint8)

    for name, (box, label) in PHOTOS.items():
        ph = photos[name]
        for s in sizes:
            half_w, half_h = s * box[2] / box[3] / 2, s / 2
            pos = [(W / 2, H / 2), (half_w + 6, half_h + 6), (W - half_w - 6, half_h + 6),
                   (half_w + 6, H - half_h - 6), (W - half_w - 6, H - half_h - 6)]
            for p in pos:
                f = blank()
                cases.append(Case("position", f, [(put(f, ph, box, s, p), label)]))
            for a in (-20, -15, -8, 8, 15, 20):
                f = blank()
                cases.append(Case("rotation", f, [(put(f, ph, box, s, (W / 2, H / 2), a), label)]))
            for kind in ("dark", "bright", "low-contrast", "side-light"):
                f = blank()
                t = put(f, ph, box, s, (W / 2, H / 2))
                cases.append(Case("lighting", light(f, kind), [(t, label)]))
            # at the edge: the face touching the left/right border, then a quarter of it outside
            for p, partial in (((half_w, H / 2), False), ((W - half_w, H / 2), False),
                               ((half_w / 2, H / 2), True), ((W - half_w / 2, H / 2), True)):
                f = blank()
                t = put(f, ph, box, s, p)
                x0, x1 = max(0, t[0]), min(W, t[0] + t[2])
                cases.append(Case("edge-cut" if partial else "edge", f, [((x0, t[1], x1 - x0, t[3]), label)], partial))
    (ba, la), (bg, lg) = PHOTOS["astronaut.png"], PHOTOS["grace_hopper.jpg"]
    for s in sizes:
        if 2.4 * s > W:
            continue
        f = blank()
        ta = put(f, photos["grace_hopper.jpg"], bg, s, (W * 0.72, H / 2), head=0.5)
        tb = put(f, photos["astronaut.png"], ba, s, (W * 0.28, H / 2), head=0.5)
        cases.append(Case("two faces", f, [(ta, lg), (tb, la)]))
    # no face: the astronaut photo's lower half (suit, flag), Grace Hopper's uniform, noise, blank, a gradient
    rng = np.random.default_rng(7)
    a, g = photos["astronaut.png"], photos["grace_hopper.jpg"]
    for src in (a[260:, :], g[380:, :], a[200:, 250:], g[420:, 100:400]):
        cases.append(Case("no face", cv2.resize(src, (W, H), interpolation=cv2.INTER_AREA), []))
    for k in range(4):
        noise = rng.integers(0, 256, (H, W, 3), np.uint8)
        cases.append(Case("no face", cv2.GaussianBlur(noise, (5 + 2 * k,) * 2, 0), []))
    cases.append(Case("no face", blank(), []))
    cases.append(Case("no face", np.tile(np.linspace(0, 255, W, dtype=np.uint8)[None, :, None], (H, 1, 3)), []))
    return cases


def inside(det, truth) -> bool:
    x, y, w, h = det
    cx, cy = x + w / 2, y + h / 2
    tx, ty, tw, th = truth
    return tx <= cx <= tx + tw and ty <= cy <= ty + th


def evaluate(rec: Recognizer, cases: list[Case], reference: Recognizer) -> dict:
    """Detection per group, false positives on no-face frames, agreement with the model alone, ms per frame."""
    found: dict[str, list[int]] = {}
    agree = [0, 0]  # agreeing, counted
    label_score: list[float] = []  # the runner's score for the true label, per found face
    fp = 0
    t = 0.0
    for c in cases:
        t0 = time.perf_counter()
        faces = rec(c.frame)
        t += time.perf_counter() - t0
        if not c.faces:
            fp += len(faces) > 0
            continue
        for truth, label in c.faces:
            hit = next((f for f in faces if inside(f.box, truth)), None)
            g = found.setdefault(c.group, [0, 0])
            g[0] += hit is not None
            g[1] += 1
            if hit is not None:
                label_score.append(hit.scores[int(label)])
            alone = reference.classify(c.frame, [truth])
            if alone and alone[0].category == label and not c.partial:
                agree[1] += 1
                agree[0] += hit is not None and hit.category == label
    frontal = [v for k, v in found.items() if k != "edge-cut"]
    return {
        "groups": {k: v[0] / v[1] for k, v in found.items()},
        "frontal": sum(v[0] for v in frontal) / max(1, sum(v[1] for v in frontal)),
        "faces": sum(v[1] for v in frontal),
        "no_face_frames": sum(1 for c in cases if not c.faces),
        "false_positive_frames": fp,
        "agreement": agree[0] / max(1, agree[1]),
        "agreement_n": agree[1],
        "label_score": float(np.mean(label_score)) if label_score else 0.0,
        "ms": 1000 * t / len(cases),
    }


def size_sweep(rec: Recognizer, size: tuple[int, int]) -> dict[int, float]:
    """Detection rate by face height alone (both photos, centred, upright)."""
    out = {}
    photos = load_photos()
    for s in (24, 32, 40, 48, 56, 64):
        hits = n = 0
        for name, (box, _label) in PHOTOS.items():
            W, H = size
            f = np.full((H, W, 3), GREY, np.uint8)
            t = put(f, photos[name], box, s, (W / 2, H / 2))
            n += 1
            hits += any(inside(x.box, t) for x in rec(f))
        out[s] = hits / n
    return out


def tilt_table(rec: Recognizer, size: tuple[int, int]) -> dict[int, tuple[float, float]]:
    """By tilt (degrees, both directions): share of found faces given their label, mean score of the label."""
    W, H = size
    photos = load_photos()
    res: dict[int, list] = {}
    for name, (box, label) in PHOTOS.items():
        for s in (48, 64, 96, 128, 160):
            for a in (-25, -20, -15, -8, 0, 8, 15, 20, 25):
                f = np.full((H, W, 3), GREY, np.uint8)
                t = put(f, photos[name], box, s, (W / 2, H / 2), a)
                hit = [x for x in rec(f) if inside(x.box, t)]
                r = res.setdefault(abs(a), [0, 0, []])
                if hit:
                    r[1] += 1
                    r[0] += hit[0].category == label
                    r[2].append(hit[0].scores[int(label)])
    return {k: (v[0] / max(1, v[1]), float(np.mean(v[2])) if v[2] else 0.0) for k, v in sorted(res.items())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer face sizes")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    print(f"machine: {os.cpu_count()} cores (shared with other jobs: load {os.getloadavg()[0]:.1f}); one thread")
    base = Recognizer.load("default", threads=1)
    info = base.model.info
    old_info = dataclasses.replace(info, crop_margin=None, crop_pad=40, crop_grow=10)
    reference = Recognizer(base.model, FaceDetector(DetectorConfig(kind="none")))
    configs = {
        "haar, pixel crop (before)": ("haar", 320, False, old_info),
        "haar, proportional crop": ("haar", 320, False, info),
        "yunet, proportional crop": ("yunet", 320, False, info),
        "yunet, proportional, aligned (now)": ("yunet", 320, True, info),
    }
    for size in ((320, 240), (640, 480)):
        cases = build_cases(size, args.quick)
        print(f"\n{size[0]}x{size[1]}: {len(cases)} frames, "
              f"{sum(len(c.faces) for c in cases if not c.partial)} whole faces")
        rows = []
        for name, (kind, dw, align, inf) in configs.items():
            model = base.model
            if inf is not info:
                model = _with_info(base.model, inf)
            rec = Recognizer(model, FaceDetector(DetectorConfig(kind=kind, detect_width=dw)), align=align)
            r = evaluate(rec, cases, reference)
            rows.append((name, r))
        rec = Recognizer(base.model, LandmarkCentred(DetectorConfig(kind="yunet")))
        rows.append(("yunet, upright, landmark-centred", evaluate(rec, cases, reference)))
        if size == (640, 480):
            rec = Recognizer(base.model, FaceDetector(DetectorConfig(kind="yunet", detect_width=0)))
            rows.append(("yunet at full size (no downscale)", evaluate(rec, cases, reference)))
        groups = list(rows[0][1]["groups"])
        head = "".join(f"{g:>13}" for g in groups)
        print(f"{'detector, crop':<36}{'frontal':>8}{head}{'FP frames':>11}{'agree':>7}{'score':>7}{'ms':>7}")
        for name, r in rows:
            cells = "".join(f"{r['groups'][g]:>13.3f}" for g in groups)
            fp = f"{r['false_positive_frames']:>5}/{r['no_face_frames']:<5}"
            print(f"{name:<36}{r['frontal']:>8.3f}{cells}{fp}{r['agreement']:>7.3f}{r['label_score']:>7.3f}{r['ms']:>7.2f}")
        print(f"  (agreement over {rows[0][1]['agreement_n']} faces the model alone gets right)")
        for align, det in ((False, FaceDetector), (True, FaceDetector), (True, LandmarkCentred)):
            rec = Recognizer(base.model, det(DetectorConfig(kind="yunet")), align=align)
            tab = tilt_table(rec, size)
            what = ("aligned" if align else "plain") + (", centred" if det is LandmarkCentred else "")
            print(f"  yunet {what} by tilt (right, label score): "
                  + ", ".join(f"{a}deg {r:.2f}/{sc:.3f}" for a, (r, sc) in tab.items()))
        for kind in ("haar", "yunet"):
            rec = Recognizer(base.model, FaceDetector(DetectorConfig(kind=kind)))
            sweep = size_sweep(rec, size)
            print(f"  {kind} detection by face height: " + ", ".join(f"{s}px {v:.2f}" for s, v in sweep.items()))
    return 0


class LandmarkCentred(FaceDetector):
    """YuNet with each box moved sideways to centre on the eye-mouth midline (measured, not kept)."""

    def detect(self, pixels):  # noqa: ANN001, ANN201
        from ferhal.fer.detect import Detection

        out = []
        for d in super().detect(pixels):
            if d.landmarks:
                (rx, _), (lx, _), _, (mr, _), (ml, _) = d.landmarks
                cx = ((rx + lx) / 2 + (mr + ml) / 2) / 2
                x, y, w, h = d.box
                d = Detection((round(cx - w / 2), y, w, h), d.landmarks, d.score)
            out.append(d)
        return out


def _with_info(model, info):  # noqa: ANN001, ANN202 - the same session read with other metadata
    from ferhal.fer.model import Model

    return Model(model.path, model.session, info)


if __name__ == "__main__":
    sys.exit(main())
