"""FER runner benchmark: frames/s and time per stage at 320x240 and 640x480, per model and thread count.

Stages per frame: decode (JPEG -> pixels, grey), detect (YuNet, the default; Haar as the peer), infer
(crop + one batched ONNX run + rules), encode (the ExpressionMessage to CBOR for publishing). Models: the
shipped mini-Xception, and the ESR-9 graph built from made-up weights of the real shapes (the real branch
weights cannot be had here). Peers measured in the same run: Haar beside YuNet (and YuNet on a smaller copy)
against issue 20's fps goals, the camera rates to keep up with (iCub 320x240 at 30 fps, Pepper 640x480 at
24 fps), mini-Xception vs ESR-9, and face detection on the whole-factor downscaled copy vs at full size.

    python bench/fer.py [--frames 60] [--detectors-only]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from ferhal.fer import DetectorConfig, Recognizer
from ferhal.fer.descriptor import load_descriptor
from ferhal.fer.esr9_export import BASE_LAYERS, BRANCH_LAYERS, build_esr9, expected_shapes
from ferhal.fer.node import FerNode
from ferhal.protocol import Encoding, FrameMessage, encode, now_us

TARGETS = {(320, 240): 30.0, (640, 480): 24.0}


def made_up_esr9(path: Path) -> Path:
    """ESR-9 with random weights of the real shapes (docs/HARDWARE.md §4), saved as ONNX."""
    import onnx

    rng = np.random.default_rng(0)

    def state(layers, fc):
        sd = {}
        for k, shape in expected_shapes(layers, fc).items():
            if k.endswith("running_var") or (k.startswith("bn") and k.endswith("weight")):
                sd[k] = rng.uniform(0.5, 1.5, shape).astype(np.float32)
            else:
                sd[k] = (rng.standard_normal(shape) * 0.05).astype(np.float32)
        return sd

    info = load_descriptor("esr9", scores="logits", affect="affect", heads=9)
    branches = [state(BRANCH_LAYERS, True) for _ in range(9)]
    model = build_esr9(state(BASE_LAYERS, False), branches, info.to_props())
    onnx.save(model, str(path))
    return path


def frame_of(size: tuple[int, int]) -> FrameMessage:
    """Grace Hopper's portrait letterboxed into a camera frame, as ferhal-cam would send it (JPEG q80)."""
    src = cv2.imread(str(resources.files("ferhal").joinpath("data", "faces", "grace_hopper.jpg")))
    w, h = size
    s = min(w / src.shape[1], h / src.shape[0])
    small = cv2.resize(src, (round(src.shape[1] * s), round(src.shape[0] * s)), interpolation=cv2.INTER_AREA)
    img = np.zeros((h, w, 3), np.uint8)
    y, x = (h - small.shape[0]) // 2, (w - small.shape[1]) // 2
    img[y : y + small.shape[0], x : x + small.shape[1]] = small
    data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()
    return FrameMessage(source="cam0", width=w, height=h, encoding=Encoding.JPEG, data=data)


def run(
    model: str, size: tuple[int, int], threads: int, frames: int, detect_width: int = 320, detector: str = "yunet"
) -> dict:
    """Time ``frames`` frames through FerNode.process + encode; medians per stage in ms, and frames/s."""
    cv2.setNumThreads(threads)
    rec = Recognizer.load(model, threads=threads, detector=DetectorConfig(kind=detector, detect_width=detect_width))
    node = FerNode(rec)
    base = frame_of(size)
    stages: dict[str, list[float]] = {"decode": [], "detect": [], "infer": [], "encode": []}
    faces = []
    for i in range(3):  # warm up
        node.process(base.replace(seq=i, stamp=now_us()))
    t_start = time.perf_counter()
    for i in range(frames):
        msg = node.process(base.replace(seq=i, stamp=now_us()))
        t0 = time.perf_counter()
        if msg is not None:
            encode(msg)
        t1 = time.perf_counter()
        t = rec.times
        stages["decode"].append(t.decode)
        stages["detect"].append(t.detect)
        stages["infer"].append(t.infer)
        stages["encode"].append(t1 - t0)
        faces.append(t.faces)
    wall = time.perf_counter() - t_start
    out = {k: 1000 * statistics.median(v) for k, v in stages.items()}
    out["fps"] = frames / wall
    out["faces"] = statistics.median(faces)
    return out


GOAL_FPS = {(320, 240): 160.0, (640, 480): 100.0}  # issue 20, one core, mini-Xception, detection included


def detector_table(frames: int) -> None:
    """Haar beside YuNet (and YuNet on a smaller copy) with mini-Xception on one core, detection included."""
    print("detectors, mini-xception, 1 thread: median ms per stage, fps of the whole loop")
    print(f"{'detector':<22}{'size':<9}{'faces':>6}{'decode':>8}{'detect':>8}{'infer':>8}{'fps':>8}{'goal':>7}"
          f"{'ratio':>7}")
    peers = (("haar (before)", "haar", 320), ("yunet", "yunet", 320), ("yunet, detect 160", "yunet", 160))
    for size in TARGETS:
        for name, kind, dw in peers:
            r = run("default", size, 1, frames, detect_width=dw, detector=kind)
            goal = GOAL_FPS[size]
            print(f"{name:<22}{size[0]}x{size[1]:<5}{r['faces']:>6.0f}{r['decode']:>8.2f}{r['detect']:>8.2f}"
                  f"{r['infer']:>8.2f}{r['fps']:>8.1f}{goal:>7.0f}{r['fps'] / goal:>7.2f}")
    print()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--detectors-only", action="store_true", help="only the Haar / YuNet table")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores (shared, noisy); frames per cell: {args.frames}")
    detector_table(args.frames)
    if args.detectors_only:
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        esr9 = str(made_up_esr9(Path(tmp) / "esr9.onnx"))
        header = (
            f"{'model':<14}{'size':<9}{'thr':>4}{'faces':>6}{'decode':>8}{'detect':>8}{'infer':>8}"
            f"{'encode':>8}{'fps':>8}{'target':>8}{'ratio':>7}"
        )
        print("median ms per stage")
        print(header)
        results = {}
        for name, model in (("mini-xception", "default"), ("esr9 (made-up)", esr9)):
            for size in TARGETS:
                for threads in (1, 2):
                    r = run(model, size, threads, args.frames)
                    results[(name, size, threads)] = r
                    target = TARGETS[size]
                    print(
                        f"{name:<14}{size[0]}x{size[1]:<5}{threads:>4}{r['faces']:>6.0f}{r['decode']:>8.2f}"
                        f"{r['detect']:>8.2f}{r['infer']:>8.2f}{r['encode']:>8.3f}{r['fps']:>8.1f}{target:>8.0f}"
                        f"{r['fps'] / target:>7.2f}"
                    )
        print("\nratios")
        for size in TARGETS:
            for threads in (1, 2):
                mx, es = results[("mini-xception", size, threads)], results[("esr9 (made-up)", size, threads)]
                print(
                    f"  {size[0]}x{size[1]} {threads} thr: esr9 infer / mini-xception infer = "
                    f"{es['infer'] / mx['infer']:.1f}x, "
                    f"fps mini-xception / esr9 = {mx['fps'] / es['fps']:.2f}"
                )
        full = run("default", (640, 480), 1, args.frames, detect_width=0)
        ds = results[("mini-xception", (640, 480), 1)]
        print(
            f"  640x480 1 thr: detect at full size {full['detect']:.2f} ms vs on the 320x240 copy "
            f"{ds['detect']:.2f} ms = {full['detect'] / ds['detect']:.2f}x; "
            f"fps {full['fps']:.1f} vs {ds['fps']:.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
