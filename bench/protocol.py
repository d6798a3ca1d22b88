"""Protocol v1 vs the reference middleware's encoding: encode+decode time and wire size.

The peer is the ``wrapyfi`` package (0.5.0): its JSON encoder, which wraps numpy arrays as
base64 of ``np.save``, measured in the same run on the same content. Prints a table and ratios.
Run: ``pip install '.[bench]' && python bench/protocol.py [--json]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from ferhal import Expression
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, decode, encode

try:
    from wrapyfi.utils.serialization_encoders import JsonDecodeHook, JsonEncoder
except ImportError:  # pragma: no cover - the benchmark says what it needs
    raise SystemExit("bench/protocol.py needs wrapyfi: pip install 'ferhal[bench]'") from None


def best_time(fn: Callable[[], Any], budget_s: float = 1.0, repeats: int = 7) -> float:
    """The best (minimum) per-call time of ``fn`` over ``repeats`` runs, as timeit advises."""
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt > budget_s / repeats / 4:
            break
        n *= 2
    per = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        per.append((time.perf_counter() - t0) / n)
    return min(per)


def test_image(w: int, h: int) -> np.ndarray:
    """A real photograph when scikit-image is present (NASA's astronaut), else a smooth gradient."""
    try:
        from skimage import data

        img = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR)
    except ImportError:
        y, x = np.mgrid[0:512, 0:512]
        img = np.dstack([(x // 2) % 256, (y // 2) % 256, ((x + y) // 4) % 256]).astype(np.uint8)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


def wrapyfi_pair() -> tuple[Callable[[Any], str], Callable[[str], Any]]:
    enc = JsonEncoder()
    hook = JsonDecodeHook()
    return (lambda obj: json.dumps(obj, cls=JsonEncoder) if enc else ""), (
        lambda s: json.loads(s, object_hook=hook.object_hook)
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the figures as JSON too")
    ap.add_argument("--budget", type=float, default=1.0, help="seconds per measurement")
    args = ap.parse_args()
    w_enc, w_dec = wrapyfi_pair()
    stamp = 1700000000000000

    expr = ExpressionMessage(seq=7, stamp=stamp, source="esr9", category=Expression.HAPPY, confidence=0.875)
    expr_plain = {"source": "esr9", "seq": 7, "stamp": stamp, "category": "happy", "confidence": 0.875}

    jpeg = cv2.imencode(".jpg", test_image(320, 240), [cv2.IMWRITE_JPEG_QUALITY, 85])[1]
    jpeg_msg = FrameMessage(seq=1, stamp=stamp, source="cam0", width=320, height=240,
                            encoding=Encoding.JPEG, data=jpeg.tobytes())
    jpeg_plain = {"source": "cam0", "seq": 1, "stamp": stamp, "image": jpeg}

    bgr = test_image(640, 480)
    bgr_msg = FrameMessage(seq=2, stamp=stamp, source="cam0", width=640, height=480,
                           encoding=Encoding.BGR8, data=bgr.tobytes())
    bgr_plain = {"source": "cam0", "seq": 2, "stamp": stamp, "image": bgr}

    cases = [
        ("expression", expr, expr_plain, 0),
        ("jpeg 320x240", jpeg_msg, jpeg_plain, len(jpeg_msg.data)),
        ("bgr8 640x480", bgr_msg, bgr_plain, len(bgr_msg.data)),
    ]
    rows = []
    for name, msg, plain, image_bytes in cases:
        wire = encode(msg)
        assert decode(wire) == msg
        wtext = w_enc(plain)
        back = w_dec(wtext)
        if "image" in plain:
            assert np.array_equal(back["image"], plain["image"])
        t_ours = best_time(lambda m=msg: decode(encode(m)), args.budget)
        t_peer = best_time(lambda p=plain: w_dec(w_enc(p)), args.budget)
        rows.append({
            "case": name,
            "ferhal_us": t_ours * 1e6,
            "wrapyfi_us": t_peer * 1e6,
            "speedup": t_peer / t_ours,
            "ferhal_bytes": len(wire),
            "wrapyfi_bytes": len(wtext.encode()),
            "size_ratio": len(wtext.encode()) / len(wire),
            "ferhal_GBps": image_bytes / t_ours / 1e9 if image_bytes else None,
            "wrapyfi_GBps": image_bytes / t_peer / 1e9 if image_bytes else None,
        })

    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}")
    print(f"{'case':<14} {'ferhal enc+dec':>15} {'wrapyfi enc+dec':>16} {'speed-up':>9} "
          f"{'ferhal B':>10} {'wrapyfi B':>10} {'size x':>7} {'ferhal GB/s':>12} {'wrapyfi GB/s':>13}")
    for r in rows:
        gb = f"{r['ferhal_GBps']:.2f}" if r["ferhal_GBps"] else "-"
        wgb = f"{r['wrapyfi_GBps']:.3f}" if r["wrapyfi_GBps"] else "-"
        print(f"{r['case']:<14} {r['ferhal_us']:>12.2f} us {r['wrapyfi_us']:>13.2f} us {r['speedup']:>8.1f}x "
              f"{r['ferhal_bytes']:>10} {r['wrapyfi_bytes']:>10} {r['size_ratio']:>6.2f}x {gb:>12} {wgb:>13}")
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
