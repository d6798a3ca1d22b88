"""Benchmark: the C codec (protocol/c, gcc -O2 and -Os) against the Python codec on the same messages.

    python bench/c_codec.py [--n 1000000]

Builds protocol/c/tests/bench.c with gcc into a temporary folder, runs it, times the same
operations in Python (ferhal.protocol) and prints ns per operation with the ratio.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import timeit
from importlib.resources import files
from pathlib import Path

from ferhal import Expression
from ferhal.protocol import Deframer, Encoding, ExpressionMessage, FrameMessage, decode, encode, frame

C_DIR = Path(str(files("ferhal.protocol") / "c"))
FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


def run_c(opt: str, n: int, tmp: Path) -> dict[str, float]:
    exe = tmp / f"bench{opt}"
    subprocess.run(["gcc", *FLAGS, opt, "-I", str(C_DIR), str(C_DIR / "ferhal_proto.c"),
                    str(C_DIR / "tests" / "bench.c"), "-o", str(exe)], check=True)
    out = subprocess.run([str(exe), str(n)], check=True, capture_output=True, text=True).stdout
    return {name: float(ns) for name, ns in (line.split() for line in out.splitlines())}


def per_op(fn, n: int) -> float:
    """Best of 5 runs, ns per call."""
    return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e9


def run_python(n: int) -> dict[str, float]:
    expr = ExpressionMessage(category=Expression.HAPPY, source="esr9", seq=7, stamp=1700000000000000,
                             confidence=0.875)
    image = bytes((i * 131 + 7) % 256 for i in range(20000))
    jpeg = FrameMessage(width=320, height=240, encoding=Encoding.JPEG, data=image, source="cam0", seq=1,
                        stamp=1700000000000000)
    out = {}
    for label, msg, count in (("expression", expr, n // 20), ("jpeg20k", jpeg, max(1, n // 2000))):
        wire, framed = encode(msg), frame(msg)
        d = Deframer(max_message_size=32768)
        out[f"{label}_encode"] = per_op(lambda m=msg: encode(m), count)
        out[f"{label}_decode"] = per_op(lambda w=wire: decode(w), count)
        out[f"{label}_encode_framed"] = per_op(lambda m=msg: frame(m), count)
        out[f"{label}_deframe_decode"] = per_op(lambda f=framed, d=d: d.feed(f), count)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1_000_000, help="C iterations for the expression (frames: n/100)")
    args = p.parse_args()
    if shutil.which("gcc") is None:
        print("bench/c_codec.py: gcc is not installed", file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        c_o2 = run_c("-O2", args.n, Path(tmp))
        c_os = run_c("-Os", args.n, Path(tmp))
    py = run_python(args.n)
    print(f"{'operation':<28} {'C -O2 ns':>10} {'C -Os ns':>10} {'Python ns':>11} {'Python/C-O2':>12}")
    for name in c_o2:
        print(f"{name:<28} {c_o2[name]:>10.0f} {c_os[name]:>10.0f} {py[name]:>11.0f} {py[name] / c_o2[name]:>11.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
