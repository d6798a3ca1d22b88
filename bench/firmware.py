"""Benchmark: the LED-board firmware and the C codec on Cortex-M (QEMU lm3s6965evb) against x86-64.

    python bench/firmware.py [--messages 2000]

1. Code size of protocol/c (-Os, object and as linked into the LED board with --gc-sections) per
   target (Cortex-M3, Cortex-M0+, x86-64) and configuration (everything; FERHAL_NO_FRAMES), the
   image's flash and RAM and its worst-case stack (firmware/led_board/size_report.py).
2. Instructions per operation on the Cortex-M3: firmware/led_board/bench.c under QEMU
   `-icount shift=0`, calibrated by a loop of known length. Peer: the same operations timed on
   x86-64 (protocol/c/tests/bench.c, gcc -Os) in the same run.
3. Messages per second through the emulated UART: a burst of expressions (alternating categories,
   so each one changes the LEDs and sends a status back) to the firmware in QEMU, until its status
   says it showed them all. Peers: the Python LED-board mock over a pty, the same way, and the
   115200-baud line rate (QEMU's UART model does not pace bytes).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import serial

from ferhal import Expression
from ferhal.protocol import Deframer, ExpressionMessage, StatusMessage, frame

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "firmware" / "led_board"
PROTO = ROOT / "protocol" / "c"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Os"]
QEMU = ["qemu-system-arm", "-M", "lm3s6965evb", "-display", "none", "-monitor", "none", "-nodefaults",
        "-net", "none"]


def make(build: Path, *options: str, target: str = "all") -> Path:
    subprocess.run(["make", "-s", "-C", str(FW), f"BUILD={build}", f"PYTHON={sys.executable}", *options, target],
                   check=True, capture_output=True, text=True)
    return build


def object_size(cc: str, size: str, flags: list[str], tmp: Path, name: str) -> int:
    """text + data of ferhal_proto.c compiled alone."""
    obj = tmp / f"{name}.o"
    subprocess.run([cc, *STRICT, *flags, "-c", str(PROTO / "ferhal_proto.c"), "-o", str(obj)], check=True)
    out = subprocess.run([size, str(obj)], check=True, capture_output=True, text=True).stdout.splitlines()[1].split()
    return int(out[0]) + int(out[1])


def sizes(tmp: Path) -> list[dict[str, object]]:
    rows = []
    for cpu in ("cortex-m3", "cortex-m0plus"):
        for frames in ("1", "0"):
            build = make(tmp / f"{cpu}-{frames}", f"CPU={cpu}", f"FRAMES={frames}")
            rep = json.loads((build / "size_report.json").read_text())
            flags = [f"-mcpu={cpu}", "-mthumb", "-ffunction-sections"]
            flags += [] if frames == "1" else ["-DFERHAL_NO_FRAMES"]
            rows.append({"target": cpu, "frames": frames == "1",
                         "codec_object": object_size("arm-none-eabi-gcc", "arm-none-eabi-size", flags, tmp,
                                                     f"{cpu}{frames}"),
                         "codec_linked": rep["codec_flash"], "flash": rep["flash"], "ram": rep["ram"],
                         "stack_worst": rep["stack_worst"], "decode_stack": rep["decode_stack"]})
    for frames in ("1", "0"):
        flags = ["-ffunction-sections"] + ([] if frames == "1" else ["-DFERHAL_NO_FRAMES"])
        rows.append({"target": "x86-64", "frames": frames == "1",
                     "codec_object": object_size("gcc", "size", flags, tmp, f"x86{frames}"),
                     "codec_linked": None, "flash": None, "ram": None, "stack_worst": None, "decode_stack": None})
    return rows


def instructions(tmp: Path) -> dict[str, int]:
    build = make(tmp / "bench", target="bench")
    out = subprocess.run([*QEMU, "-kernel", str(build / "bench.elf"), "-serial", "stdio", "-icount", "shift=0",
                          "-semihosting-config", "enable=on,target=native"],
                         check=True, capture_output=True, text=True, timeout=120).stdout
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^insns (\S+) (\d+)$", out, re.M)}


def x86_ns(tmp: Path) -> dict[str, float]:
    exe = tmp / "bench_x86"
    subprocess.run(["gcc", *STRICT, "-I", str(PROTO), str(PROTO / "ferhal_proto.c"), str(PROTO / "tests" / "bench.c"),
                    "-o", str(exe)], check=True)
    out = subprocess.run([str(exe), "200000"], check=True, capture_output=True, text=True).stdout
    return {name: float(ns) for name, ns in (line.split() for line in out.splitlines())}


def burst(port: serial.SerialBase, n: int) -> float:
    """Send n expressions (alternating happy/sad) at once; seconds until a status says all n were shown."""
    d = Deframer()
    frames = b"".join(frame(ExpressionMessage(seq=i, stamp=i, source="bench", category=Expression(1 + (i % 2))))
                      for i in range(n))
    port.reset_input_buffer()
    t0 = time.perf_counter()
    # written from a thread while this one reads: the board's statuses must drain, or both ends stall
    writer = threading.Thread(target=port.write, args=(frames,), daemon=True)
    writer.start()
    deadline = t0 + 120
    while time.perf_counter() < deadline:
        for msg in d.feed(port.read(max(1, port.in_waiting))):
            if isinstance(msg, StatusMessage) and re.search(rf"; shown {n + 1}\b", msg.detail or ""):
                elapsed = time.perf_counter() - t0
                writer.join(timeout=10)
                return elapsed
    raise RuntimeError("the board did not report all messages within 120 s")


def warm(port: serial.SerialBase, boot: bool) -> None:
    """After the boot status (QEMU holds the guest until we connect; pyserial's open flushes a pty's
    input, so the mock's is gone), one expression (the counter is then 1), and its status read."""
    d, deadline = Deframer(), time.monotonic() + 20
    while boot and not any(isinstance(m, StatusMessage) for m in d.feed(port.read(max(1, port.in_waiting)))):
        if time.monotonic() > deadline:
            raise RuntimeError("no boot status")
    port.write(frame(ExpressionMessage(seq=0, stamp=0, source="bench", category=Expression.SAD)))
    while time.monotonic() < deadline:
        if any("shown 1;" in (m.detail or "") for m in d.feed(port.read(max(1, port.in_waiting)))
               if isinstance(m, StatusMessage)):
            return
    raise RuntimeError("no status for the first expression")


def uart_rates(tmp: Path, n: int) -> dict[str, float]:
    build = make(tmp / "uart")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        tcp = s.getsockname()[1]
    qemu = subprocess.Popen([*QEMU, "-kernel", str(build / "led_board.elf"), "-serial",
                             f"tcp:127.0.0.1:{tcp},server=on,wait=on"], stderr=subprocess.DEVNULL)
    mock = subprocess.Popen([sys.executable, "-m", "ferhal.firmware_mocks.cli", "led-board", "--heartbeat", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        for _ in range(200):
            try:
                port = serial.serial_for_url(f"socket://127.0.0.1:{tcp}", timeout=0.05)
                break
            except serial.SerialException:
                time.sleep(0.05)
        warm(port, True)
        t_qemu = burst(port, n)
        port.close()
        assert mock.stdout is not None
        pty = serial.serial_for_url(mock.stdout.readline().strip(), timeout=0.05)
        warm(pty, False)
        t_mock = burst(pty, n)
        pty.close()
    finally:
        qemu.kill()
        mock.terminate()
        qemu.wait()
        mock.wait()
    framed = len(frame(ExpressionMessage(seq=1000, stamp=1000, source="bench", category=Expression.HAPPY)))
    return {"qemu": n / t_qemu, "mock": n / t_mock, "line": 115200 / 10 / framed, "framed_bytes": framed}


def main() -> int:
    """Run everything and print markdown tables for bench/RESULTS.md."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--messages", type=int, default=2000)
    args = p.parse_args()
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "gcc", "make"):
        if shutil.which(tool) is None:
            print(f"bench/firmware.py: {tool} is not installed (see .ci/run)", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rows = sizes(tmp)
        print("| target | frames | codec .o (B) | codec linked (B) | image flash (B) | RAM (B) | worst stack (B) |"
              " ferhal_decode stack (B) |")
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            cells = ["—" if r[k] is None else str(r[k]) for k in ("codec_object", "codec_linked", "flash", "ram",
                                                                 "stack_worst", "decode_stack")]
            print(f"| {r['target']} | {'yes' if r['frames'] else 'no'} | " + " | ".join(cells) + " |")
        insns = instructions(tmp)
        ns = x86_ns(tmp)
        print("\n| operation | Cortex-M3 instructions | x86-64 ns (gcc -Os) |")
        print("|---|---|---|")
        peer = {"decode_expression": "expression_decode", "encode_expression": "expression_encode",
                "encode_framed_expression": "expression_encode_framed",
                "deframe_decode_expression": "expression_deframe_decode"}
        for name, count in insns.items():
            x = ns.get(peer.get(name, ""))
            print(f"| {name} | {count} | {'—' if x is None else f'{x:.0f}'} |")
        rates = uart_rates(tmp, args.messages)
        print(f"\n{args.messages} expressions of {rates['framed_bytes']} B framed, alternating categories:")
        print("| receiver | msg/s | ÷ line rate (115200 8N1) |")
        print("|---|---|---|")
        for who in ("qemu", "mock"):
            print(f"| {'firmware in QEMU (TCP chardev)' if who == 'qemu' else 'Python mock (pty)'} |"
                  f" {rates[who]:,.0f} | {rates[who] / rates['line']:.1f}× |")
        print(f"| line rate | {rates['line']:,.0f} | 1.0× |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
