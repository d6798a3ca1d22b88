"""Size report of a linked firmware image: flash and RAM per object, and the worst-case stack.

Flash and RAM come from the linker map (only input sections that survived --gc-sections); the
stack from gcc's -fcallgraph-info=su files (.ci): each function's own frame plus the deepest call
path under it. Worst case = the deepest path from main, plus the deepest interrupt handler path,
plus the 32-byte exception frame the core pushes (handlers share one priority, so none nests).
Prints a table and writes size_report.json next to the objects.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

EXCEPTION_FRAME = 32  # r0-r3, r12, lr, pc, xpsr
ROOTS_ISR = ("systick_handler", "uart0_handler")

_SECTION = re.compile(r"^ (\.(?:text|rodata|data|bss)\S*)\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S+)$", re.M)
_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_FRAME = re.compile(r"(\d+) bytes \((static|dynamic|dynamic,bounded)\)")


def map_sizes(map_text: str) -> dict[str, dict[str, int]]:
    """{object name: {"flash": bytes, "ram": bytes}} from a GNU ld map file."""
    body = map_text.split("Linker script and memory map", 1)[-1]
    body = re.sub(r"^ (\.\S+)\n\s+", r" \1 ", body, flags=re.M)  # long section names wrap a line
    out: dict[str, dict[str, int]] = defaultdict(lambda: {"flash": 0, "ram": 0})
    for name, _addr, size, obj in _SECTION.findall(body):
        n = int(size, 16)
        if not n or not obj.endswith((".o", ")")):
            continue
        key = Path(obj.split("(")[0]).name if obj.endswith(".o") else obj.rsplit("(", 1)[-1].rstrip(")")
        if name.startswith((".text", ".rodata")):
            out[key]["flash"] += n
        elif name.startswith(".data"):
            out[key]["flash"] += n
            out[key]["ram"] += n
        else:
            out[key]["ram"] += n
    return dict(out)


def call_graph(ci_files: list[Path]) -> tuple[dict[str, int], dict[str, set[str]], set[str]]:
    """(own frame per function, callees per function, functions with a dynamic frame)."""
    frames: dict[str, int] = {}
    calls: dict[str, set[str]] = defaultdict(set)
    dynamic: set[str] = set()
    for ci in ci_files:
        text = ci.read_text(encoding="utf-8", errors="replace")
        for title, label in _NODE.findall(text):
            m = _FRAME.search(label)
            if m:
                frames[title] = int(m.group(1))
                if m.group(2) != "static":
                    dynamic.add(title)
            else:
                frames.setdefault(title, 0)  # an external function (libc, libgcc): a leaf here
        for src, dst in _EDGE.findall(text):
            calls[src].add(dst)
    return frames, calls, dynamic


def deepest(fn: str, frames: dict[str, int], calls: dict[str, set[str]], seen: tuple[str, ...] = ()) -> int:
    """The largest stack use of a call from ``fn`` down; recursion is an error (the firmware has none)."""
    if fn in seen:
        raise SystemExit(f"size_report: recursion through {fn}: no worst-case stack")
    return frames.get(fn, 0) + max((deepest(c, frames, calls, (*seen, fn)) for c in calls.get(fn, ())), default=0)


def main(argv: list[str] | None = None) -> int:
    """Print the report for one image."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--elf", type=Path, required=True)
    p.add_argument("--objects", type=Path, required=True, help="folder with the .o, .ci files and the .map")
    p.add_argument("--size", default="arm-none-eabi-size")
    args = p.parse_args(argv)
    maps = list(args.objects.glob("*.map"))
    per_object = map_sizes(maps[0].read_text(encoding="utf-8", errors="replace")) if maps else {}
    sections = subprocess.run([args.size, "-A", str(args.elf)], capture_output=True, text=True, check=True).stdout
    sec = {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\.\S+)\s+(\d+)\s+\d+", sections, re.M)}
    flash = sec.get(".text", 0) + sec.get(".ARM.exidx", 0) + sec.get(".data", 0)
    ram = sec.get(".data", 0) + sec.get(".bss", 0)
    stack_reserved = sec.get(".stack", 0)
    frames, calls, dynamic = call_graph(sorted(args.objects.glob("*.ci")))
    main_path = deepest("main", frames, calls) if "main" in frames else 0
    isr_path = max((deepest(r, frames, calls) for r in ROOTS_ISR if r in frames), default=0)
    worst = main_path + isr_path + EXCEPTION_FRAME
    codec = per_object.get("ferhal_proto.o", {"flash": 0, "ram": 0})
    report = {
        "elf": str(args.elf), "flash": flash, "ram": ram, "stack_reserved": stack_reserved,
        "stack_worst": worst, "stack_main": main_path, "stack_isr": isr_path,
        "codec_flash": codec["flash"], "per_object": per_object,
        "decode_stack": deepest("ferhal_decode", frames, calls) if "ferhal_decode" in frames else None,
        "encode_framed_stack": (deepest("ferhal_encode_framed", frames, calls)
                                if "ferhal_encode_framed" in frames else None),
        "dynamic_frames": sorted(dynamic),
    }
    print(f"size report: {args.elf.name}")
    print(f"  flash {flash} B (codec + framing {codec['flash']} B), RAM {ram} B static + {stack_reserved} B stack")
    print(f"  worst-case stack {worst} B = main {main_path} + interrupt {isr_path} + exception frame "
          f"{EXCEPTION_FRAME}; ferhal_decode {report['decode_stack']} B")
    for obj, s in sorted(per_object.items(), key=lambda kv: -kv[1]["flash"]):
        print(f"  {obj:24} flash {s['flash']:6} B  ram {s['ram']:6} B")
    if dynamic:
        print(f"  dynamic stack frames (not bounded by this report): {', '.join(sorted(dynamic))}")
    (args.objects / "size_report.json").write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    if worst > stack_reserved:
        print(f"size_report: worst-case stack {worst} B exceeds the {stack_reserved} B reserved", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
