"""Benchmark: expression messages through the serial framing (pty, loop://) and ISO-TP on virtual CAN.

Each figure is printed next to its peer, the theoretical line rate of the real link: a pty and
python-can's virtual bus enforce no bit rate, so what they measure is ferhal's software cost,
and the ratio says how far that is from being the bottleneck on real wires.

    python bench/link.py [--n 2000]
"""

from __future__ import annotations

import argparse
import os
import threading
import time
import tty
import uuid

import serial

from ferhal import Expression
from ferhal.protocol import Deframer, ExpressionMessage, encode, frame
from ferhal.protocol.can import CanConfig, CanLink

BAUD = 115200
CAN_BITRATE = 500_000
FD_DATA_BITRATE = 2_000_000

MESSAGES = {
    "small": ExpressionMessage(category=Expression.HAPPY, source="esr9", seq=7, stamp=1700000000000000,
                               confidence=0.875),
    "full": ExpressionMessage(category=Expression.ANGER, source="esr9", seq=4294967295, stamp=1700000000000000,
                              confidence=0.5, votes=(0, 1, 0, 0, 0, 0, 7, 1),
                              scores=(0.0, 0.125, 0.0, 0.0, 0.0625, 0.0, 0.75, 0.0625), valence=-0.5,
                              arousal=0.75, face=(10, 20, 300, 300), frame=65536, raw=6),
}


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(p / 100 * len(xs)))]


# ------------------------------------------------------------------ line-rate peers


def serial_line_rate(msg: ExpressionMessage) -> float:
    """Messages/s a 115200-baud 8N1 line carries: 10 bits per framed byte."""
    return BAUD / (len(frame(msg)) * 10)


_FD_LENGTHS = (8, 12, 16, 20, 24, 32, 48, 64)


def isotp_frames(n: int, fd: bool) -> list[int]:
    """Data lengths of the CAN frames one ISO-TP transfer of n bytes uses (plus one flow control)."""
    if not fd:
        if n <= 7:
            return [8]
        cfs = -(-(n - 6) // 7)
        return [8] * (1 + cfs) + [8]  # FF, CFs (padded to 8), FC
    if n <= 7:
        return [8]
    if n <= 62:
        return [next(x for x in _FD_LENGTHS if x >= n + 2)]
    cfs = -(-(n - 62) // 63)
    return [64] * (1 + cfs) + [8]


def can_frame_time(dlen: int, fd: bool) -> float:
    """Seconds on the wire for one 11-bit data frame (no stuff bits; 3-bit interframe space).

    Classic: 44 + 8·DLC bits at 500 kbit/s. FD with bit-rate switch: ~29 arbitration-phase bits at
    500 kbit/s, and control + data + CRC (CRC-17 up to 16 bytes, CRC-21 above) + ~6 bits at 2 Mbit/s.
    """
    if not fd:
        return (44 + 8 * dlen + 3) / CAN_BITRATE
    crc = 17 + 5 if dlen <= 16 else 21 + 6
    return (29 + 3) / CAN_BITRATE + (10 + 8 * dlen + crc + 6) / FD_DATA_BITRATE


def can_line_rate(msg: ExpressionMessage, fd: bool) -> float:
    """Messages/s the bus carries for back-to-back transfers of this message."""
    return 1 / sum(can_frame_time(d, fd) for d in isotp_frames(len(encode(msg)), fd))


# ------------------------------------------------------------------ serial framing


def bench_serial(url_pair: tuple[str, str] | None, msg: ExpressionMessage, n: int) -> dict[str, float]:
    """Latency (one message in flight) and throughput (a burst) of framed messages over a serial pair."""
    if url_pair is None:
        tx = rx = serial.serial_for_url("loop://", timeout=1)
        fds: list[int] = []
    else:
        master, slave = os.openpty()
        tty.setraw(slave)
        tx = serial.serial_for_url(os.ttyname(slave), baudrate=BAUD, timeout=1)
        rx = None
        fds = [master, slave]
    d = Deframer()

    def read_some() -> list:
        if rx is not None:
            return d.feed(rx.read(max(1, rx.in_waiting)))
        return d.feed(os.read(fds[0], 65536))

    lat = []
    for i in range(n):
        m = msg.replace(seq=i)
        t0 = time.perf_counter()
        tx.write(frame(m))
        got: list = []
        while not got:
            got = read_some()
        lat.append(time.perf_counter() - t0)
        assert got == [m]
    # throughput: encode+frame on one side, deframe+decode on the other, concurrently
    done = threading.Event()
    count = [0]

    def reader() -> None:
        while count[0] < n:
            count[0] += len(read_some())
        done.set()

    th = threading.Thread(target=reader, daemon=True)
    t0 = time.perf_counter()
    th.start()
    for i in range(n):
        tx.write(frame(msg.replace(seq=i)))
    done.wait(60)
    elapsed = time.perf_counter() - t0
    tx.close()
    for fd in fds:
        os.close(fd)
    return {"p50_us": pct(lat, 50) * 1e6, "p99_us": pct(lat, 99) * 1e6, "msg_s": n / elapsed}


# ------------------------------------------------------------------ CAN


def bench_can(msg: ExpressionMessage, fd: bool, n: int) -> dict[str, float]:
    channel = f"bench-{uuid.uuid4().hex[:6]}"
    cfg = CanConfig(fd=fd)
    a, b = CanLink(cfg, channel=channel), CanLink(cfg.peer(), channel=channel)
    try:
        lat = []
        for i in range(n):
            m = msg.replace(seq=i)
            t0 = time.perf_counter()
            a.send(m)
            got = b.recv(timeout=5)
            lat.append(time.perf_counter() - t0)
            assert got == m
        got_n = [0]

        def reader() -> None:
            while got_n[0] < n and b.recv(timeout=5) is not None:
                got_n[0] += 1

        th = threading.Thread(target=reader, daemon=True)
        t0 = time.perf_counter()
        th.start()
        for i in range(n):
            a.send(msg.replace(seq=i))
        th.join(60)
        elapsed = time.perf_counter() - t0
        assert got_n[0] == n
    finally:
        a.close()
        b.close()
    return {"p50_us": pct(lat, 50) * 1e6, "p99_us": pct(lat, 99) * 1e6, "msg_s": n / elapsed}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2000, help="messages per serial run (CAN runs use n/4)")
    args = p.parse_args()
    print(f"{'link':<28} {'msg':<6} {'bytes':>5} {'p50 µs':>8} {'p99 µs':>8} {'msg/s':>9} {'line msg/s':>11} "
          f"{'ratio':>7}")
    for name, msg in MESSAGES.items():
        enc, framed = len(encode(msg)), len(frame(msg))
        rows = [
            ("serial pty (115200 peer)", bench_serial(("pty", "pty"), msg, args.n), framed, serial_line_rate(msg)),
            ("serial loop:// (115200 peer)", bench_serial(None, msg, args.n), framed, serial_line_rate(msg)),
            ("CAN classic (500k peer)", bench_can(msg, False, args.n // 4), enc, can_line_rate(msg, False)),
            ("CAN FD (500k/2M peer)", bench_can(msg, True, args.n // 4), enc, can_line_rate(msg, True)),
        ]
        for label, r, size, line in rows:
            print(f"{label:<28} {name:<6} {size:>5} {r['p50_us']:>8.0f} {r['p99_us']:>8.0f} {r['msg_s']:>9.0f} "
                  f"{line:>11.0f} {r['msg_s'] / line:>6.1f}x")
        frames_c, frames_fd = isotp_frames(enc, False), isotp_frames(enc, True)
        print(f"  ({name}: {enc} B message, {framed} B framed; ISO-TP classic {len(frames_c)} frames incl. FC, "
              f"FD {len(frames_fd)} frame(s) of {frames_fd} B)")


if __name__ == "__main__":
    main()
