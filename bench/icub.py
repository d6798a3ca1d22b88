"""Benchmark: ``show()`` to the last byte the mock board reads, against the line's physical floor.

Run: ``python bench/icub.py [-n 300]``. The driver writes to the mock through a real pty. A pty
has no baud timing (bytes arrive as fast as the kernel copies them), so the measured time is the
driver's own cost plus its 1 ms inter-command gaps; the floor a real 9600 7E1 line imposes
(bytes x 10 bits / 9600 baud + the gaps) is computed, and the projection for a real line is
floor + measured overhead. Peers measured in the same run: the reference module's way (one
write per command, 1 ms sleep, no planning) and a single raw pyserial write of the same bytes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import serial

from ferhal import Expression
from ferhal.drivers.icub_face_serial import IcubFaceDriver, LineSettings
from ferhal.firmware_mocks.icub_face import IcubFaceMock


def pct(values: list[float], q: float) -> float:
    """The q-quantile (0..1) of ``values`` by nearest rank."""
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def wait_bytes(mock: IcubFaceMock, total: int) -> float:
    """Block until the mock has read ``total`` bytes; the perf_counter of the last chunk."""
    if not mock.wait_for(lambda m: m.bytes_received >= total, timeout=5):
        raise SystemExit(f"mock received {mock.bytes_received} of {total} bytes")
    return mock.last_byte_perf


def bench_driver(mock: IcubFaceMock, drv: IcubFaceDriver, a: Expression, b: Expression, n: int
                 ) -> tuple[list[float], list[float], int, int]:
    """Alternate a <-> b; (latencies to last byte, show() return times, commands, bytes) per show."""
    base, before = mock.bytes_received, drv.stats["bytes"]
    drv.show(a)
    wait_bytes(mock, base + drv.stats["bytes"] - before)
    lat, ret = [], []
    cmds = nbytes = 0
    for i in range(n):
        base = mock.bytes_received
        before_c, before_b = drv.stats["commands"], drv.stats["bytes"]
        t0 = time.perf_counter()
        drv.show(b if i % 2 == 0 else a)
        t1 = time.perf_counter()
        last = wait_bytes(mock, base + drv.stats["bytes"] - before_b)
        lat.append(last - t0)
        ret.append(t1 - t0)
        cmds, nbytes = drv.stats["commands"] - before_c, drv.stats["bytes"] - before_b
    return lat, ret, cmds, nbytes


def bench_reference(mock: IcubFaceMock, faces: list[list[bytes]], n: int, gap: float) -> list[float]:
    """The reference module's way: the whole face, one write per command, 1 ms sleeps, raw pyserial."""
    port = serial.Serial(mock.path, 9600, write_timeout=1)  # a pty ignores data bits and parity
    try:
        lat = []
        for i in range(n):
            start = mock.bytes_received
            face = faces[i % 2]
            t0 = time.perf_counter()
            for j, cmd in enumerate(face):
                if j:
                    time.sleep(gap)
                port.write(cmd)
            last = wait_bytes(mock, start + sum(len(c) for c in face))
            lat.append(last - t0)
        return lat
    finally:
        port.close()


def bench_raw(mock: IcubFaceMock, data: bytes, n: int) -> list[float]:
    """A single pyserial write of the same bytes (no gaps): the pty's own cost."""
    port = serial.Serial(mock.path, 9600, write_timeout=1)  # a pty ignores data bits and parity
    try:
        lat = []
        for _ in range(n):
            start = mock.bytes_received
            t0 = time.perf_counter()
            port.write(data)
            lat.append(wait_bytes(mock, start + len(data)) - t0)
        return lat
    finally:
        port.close()


def ms(x: float) -> str:
    return f"{x * 1e3:.3f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", type=int, default=300, help="shows per scenario")
    args = parser.parse_args(argv)
    scenarios = [
        ("4 parts (happy<->surprise)", Expression.HAPPY, Expression.SURPRISE, False),
        ("4 parts, --drain", Expression.HAPPY, Expression.SURPRISE, True),
        ("3 parts (neutral<->anger)", Expression.NEUTRAL, Expression.ANGER, False),
        ("1 part (happy<->sad: mouth)", Expression.HAPPY, Expression.SAD, False),
    ]
    rows = []
    with tempfile.TemporaryDirectory() as tmp, IcubFaceMock() as mock:
        mapping = Path(tmp) / "bench.toml"
        mapping.write_text('[surprise]\nemotion = "sur"\nparts = "LRMS"\n')  # happy <-> surprise: 4 parts
        for name, a, b, drain in scenarios:
            line = LineSettings(drain=drain)
            with IcubFaceDriver(mock.path, mapping=str(mapping), line=line) as drv:
                if name.startswith("1 part"):
                    base, before = mock.bytes_received, drv.stats["bytes"]
                    drv.show(b)  # settle the eyelids and brows so only the mouth changes
                    wait_bytes(mock, base + drv.stats["bytes"] - before)
                lat, ret, cmds, nbytes = bench_driver(mock, drv, a, b, args.n)
                faces = [[c.encode() for c in drv.planner.commands_for(e)] for e in (b, a)]
            gaps = (cmds - 1) * line.gap
            wire = nbytes * line.bits_per_byte / line.baudrate
            ref = bench_reference(mock, faces, args.n, line.gap)  # it always writes the whole face
            raw = bench_raw(mock, b"".join(faces[0])[:nbytes], args.n)
            rows.append((name, cmds, nbytes, wire, gaps, lat, ret, ref, raw))

    print("machine: 2 cores, shared with other jobs (noisy). The mock is on a pty: no baud timing, so the")
    print("'floor' is computed (bytes x 10 bits / 9600 + 1 ms gaps) and 'overhead' = measured - gaps.")
    print()
    print("| scenario | cmds | bytes | floor ms (computed) | show->last byte p50 / p99 ms | overhead p50 / p99 ms "
          "| show() returns p50 ms | reference-style p50 / p99 ms | ferhal / reference (p50) | raw write p50 ms |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, cmds, nbytes, wire, gaps, lat, ret, ref, raw in rows:
        p50, p99 = pct(lat, 0.5), pct(lat, 0.99)
        ref50 = pct(ref, 0.5)
        print(f"| {name} | {cmds} | {nbytes} | {ms(wire + gaps)} | {ms(p50)} / {ms(p99)} | "
              f"{ms(p50 - gaps)} / {ms(p99 - gaps)} | {ms(pct(ret, 0.5))} | {ms(ref50)} / {ms(pct(ref, 0.99))} | "
              f"{p50 / ref50:.3f} | {ms(pct(raw, 0.5))} |")
    print()
    for name, _cmds, _nbytes, wire, gaps, lat, _ret, _ref, _raw in rows:
        over50, over99 = pct(lat, 0.5) - gaps, pct(lat, 0.99) - gaps
        verdict = "met" if over99 <= 0.002 else "met at p50 only" if over50 <= 0.002 else "missed"
        print(f"{name}: goal 'within 2 ms of the floor' {verdict} "
              f"(floor {ms(wire + gaps)} ms + overhead {ms(over50)} / {ms(over99)} ms at p50 / p99)")
    print(f"mean over all driver shows: {statistics.mean(x for r in rows for x in r[5]) * 1e3:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
