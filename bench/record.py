"""Benchmark ``ferhal record`` against ``mosquitto_sub -F`` writing the same stream to a file, in the same run.

Run: python bench/record.py [--frames N] [--size BYTES] [--seconds S] [--quick] (the record extra installed).
1. Throughput: a mosquitto on a free loopback port; ``ferhal record`` and ``mosquitto_sub -F '%t %l %p'`` subscribe
   at once; a publisher in its own process sends N frame messages of random (incompressible, like JPEG) bytes plus
   an expression per frame as fast as it can. Each subscriber's time from first to last byte on disk, MB/s, msg/s
   and CPU seconds (utime + stime from /proc) are printed.
2. Size per minute: the same 30 fps 640x480-JPEG-sized stream (50 kB frames, an expression per frame, a status a
   second) written with zstd, lz4 and no compression; bytes per minute and write time.
3. The demo: ``ferhal demo --record --fps 30`` at 640x480; drops, and its session's size per minute per compression.
4. Replay timing: a synthetic 30 fps session replayed through a real broker; lateness of each publish against
   the recorded schedule (p50/p99/max) and of each arrival at a subscriber (spacing against the schedule).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import random
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, State, StatusMessage, encode
from ferhal.record.reader import Reader
from ferhal.record.replay import Replayer
from ferhal.record.writer import SessionWriter

FERHAL = str(Path(sys.executable).with_name("ferhal"))
MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
T0 = 1_700_000_000_000_000_000


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_mosquitto(folder: Path) -> tuple[subprocess.Popen[bytes], int]:
    port = free_port()
    conf = folder / "mosquitto.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
                    f"max_queued_messages 0\nmax_queued_bytes 0\n")
    proc = subprocess.Popen([MOSQUITTO, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(0.5)
    return proc, port


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stream(frames: int, size: int) -> list[tuple[str, bytes]]:
    rnd = random.Random(1)
    out = []
    for i in range(frames):
        out.append(("ferhal/frames/cam", encode(FrameMessage(source="cam", seq=i, width=640, height=480,
                                                             encoding=Encoding.JPEG, data=rnd.randbytes(size)))))
        out.append(("ferhal/expressions/esr9", encode(ExpressionMessage(source="esr9", seq=i, category=i % 8,
                                                                        frame=i, confidence=0.5))))
    return out


def publisher(port: int, frames: int, size: int) -> None:
    c = mqtt.Client(callback_api_version=CallbackAPIVersion.VERSION2)
    c.connect("127.0.0.1", port)
    c.loop_start()
    info = None
    for topic, data in stream(frames, size):
        info = c.publish(topic, data, qos=0)
    if info is not None:
        info.wait_for_publish(60)
    time.sleep(0.5)
    c.disconnect()
    c.loop_stop()


def throughput(frames: int, size: int, folder: Path) -> None:
    broker, port = start_mosquitto(folder)
    items = stream(frames, size)
    total = sum(len(d) for _, d in items)
    try:
        rec_out = folder / "t.mcap"
        rec_err = open(folder / "rec.err", "wb")
        rec = subprocess.Popen([FERHAL, "record", "-o", str(rec_out), "--broker", f"mqtt://127.0.0.1:{port}", "-q"],
                               stderr=rec_err)
        sub_out = open(folder / "sub.txt", "wb")
        sub = subprocess.Popen(["mosquitto_sub", "-p", str(port), "-h", "127.0.0.1", "-t", "ferhal/#", "-F",
                                "%t %l %p"], stdout=sub_out)
        time.sleep(2.0)
        c0 = {"ferhal record": cpu_seconds(rec.pid), "mosquitto_sub -F": cpu_seconds(sub.pid)}
        pub = mp.Process(target=publisher, args=(port, frames, size))
        pub.start()
        # mosquitto_sub writes every payload plus "topic length " and a newline: done when the file has them all
        want = sum(len(d) + len(t) + len(str(len(d))) + 3 for t, d in items)
        deadline = time.monotonic() + 300
        sub_done = sub_first = None
        while time.monotonic() < deadline and sub_done is None:
            size_now = (folder / "sub.txt").stat().st_size
            if sub_first is None and size_now > 0:
                sub_first = time.monotonic()
            if size_now >= want:
                sub_done = time.monotonic()
            time.sleep(0.002)
        pub.join(120)
        time.sleep(1.0)
        c1 = {"ferhal record": cpu_seconds(rec.pid), "mosquitto_sub -F": cpu_seconds(sub.pid)}
        rec.send_signal(signal.SIGINT)
        rec.wait(60)
        sub.terminate()
        sub.wait(10)
        rec_err.close()
        sub_out.close()
        entries = list(Reader(rec_out).entries(with_data=False))
        rec_last = (entries[-1].log_time - entries[0].log_time) / 1e9 if entries else float("nan")
        got = len(entries)
        print(f"throughput: {len(items)} messages, {total / 1e6:.1f} MB ({frames} frames of {size} B + one expression "
              f"each), published as fast as one paho process can")
        print(f"  {'subscriber':<18} {'received':>9} {'seconds':>8} {'MB/s':>7} {'msg/s':>8} {'CPU s':>6}")
        rec_s = rec_last
        print(f"  {'ferhal record':<18} {got:>9} {rec_s:>8.2f} {total / 1e6 / rec_s:>7.1f} {got / rec_s:>8.0f} "
              f"{c1['ferhal record'] - c0['ferhal record']:>6.2f}   (first to last receive time in the file; "
              f"{rec_out.stat().st_size / 1e6:.1f} MB zstd file)")
        if sub_done is not None and sub_first is not None:
            sub_s = sub_done - sub_first
            print(f"  {'mosquitto_sub -F':<18} {len(items):>9} {sub_s:>8.2f} {total / 1e6 / sub_s:>7.1f} "
                  f"{len(items) / sub_s:>8.0f} {c1['mosquitto_sub -F'] - c0['mosquitto_sub -F']:>6.2f}   "
                  f"(first to last byte in its file, polled every 2 ms)")
        else:
            print("  mosquitto_sub -F did not receive everything within 300 s")
        print(f"  recorder stderr: {(folder / 'rec.err').read_text().strip()[-300:]}")
    finally:
        broker.terminate()
        broker.wait(10)


def size_per_minute(seconds: float, folder: Path) -> None:
    rnd = random.Random(2)
    fps = 30
    n = int(seconds * fps)
    frames = [encode(FrameMessage(source="cam", seq=i, width=640, height=480, encoding=Encoding.JPEG,
                                  data=rnd.randbytes(50_000))) for i in range(n)]
    exprs = [encode(ExpressionMessage(source="esr9", seq=i, category=(i // 45) % 8, frame=i, confidence=0.8,
                                      scores=tuple([0.125] * 8))) for i in range(n)]
    status = encode(StatusMessage(source="fer", state=State.ONLINE, detail="ok"))
    print(f"size per minute: {seconds:g} s of 30 fps, 50 kB frames (640x480 JPEG-sized, random bytes), "
          f"an expression per frame (scores included), a status a second; scaled to 60 s")
    print(f"  {'compression':<12} {'MB/min':>8} {'vs none':>8} {'write s':>8} {'read s':>7}")
    base = None
    for comp in ("none", "lz4", "zstd"):
        path = folder / f"size-{comp}.mcap"
        t = time.perf_counter()
        w = SessionWriter(path, compression=comp)
        for i in range(n):
            log = T0 + int(i * 1e9 / fps)
            w.add_received("ferhal/frames/cam", frames[i], False, log)
            w.add_received("ferhal/expressions/esr9", exprs[i], False, log + 20_000_000)
            if i % fps == 0:
                w.add_received("ferhal/status/fer", status, False, log)
        w.close()
        wt = time.perf_counter() - t
        t = time.perf_counter()
        sum(1 for _ in Reader(path).entries())
        rt = time.perf_counter() - t
        mb = path.stat().st_size / 1e6 * 60 / seconds
        base = base or mb
        print(f"  {comp:<12} {mb:>8.1f} {mb / base:>8.3f} {wt:>8.2f} {rt:>7.2f}")
    # the same without frames: what compression does to the CBOR part alone
    print("  expressions and statuses only (no frames):")
    base = None
    for comp in ("none", "lz4", "zstd"):
        path = folder / f"small-{comp}.mcap"
        w = SessionWriter(path, compression=comp)
        for i in range(n):
            w.add_received("ferhal/expressions/esr9", exprs[i], False, T0 + int(i * 1e9 / fps))
        w.close()
        kb = path.stat().st_size / 1e3 * 60 / seconds
        base = base or kb
        print(f"  {comp:<12} {kb:>8.1f} kB/min {kb / base:>6.3f}")


def _no_delay(client: mqtt.Client, userdata: object, sock) -> None:
    import socket

    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def demo_size(seconds: float, folder: Path) -> None:
    """``ferhal demo --record --fps 30`` (640x480 JPEG camera), then its session rewritten with each compression."""
    out = folder / "demo"
    t = time.monotonic()
    r = subprocess.run([FERHAL, "demo", "--seconds", f"{seconds:g}", "--fps", "30", "--record", "--out", str(out),
                        "--no-table"], capture_output=True, text=True, timeout=600)
    line = next((x for x in r.stdout.splitlines() if "session recorded" in x), r.stdout[-300:] + r.stderr[-300:])
    src = out / "session.mcap"
    print(f"demo at 30 fps, 640x480 JPEG camera, {seconds:g} s (exit {r.returncode}, {time.monotonic() - t:.0f} s): "
          f"{line.strip()}")
    if not src.exists():
        return
    reader = Reader(src)
    entries = list(reader.entries())
    print(f"  the recorder's own count of drops: {reader.session.metadata.get('ferhal.recorder', {}).get('dropped')}")
    span = (entries[-1].log_time - entries[0].log_time) / 1e9
    by_topic: dict[str, int] = {}
    for e in entries:
        by_topic[e.topic] = by_topic.get(e.topic, 0) + 1
    frames = by_topic.get("ferhal/frames/webcam", 0)
    print(f"  {len(entries)} messages over {span:.1f} s; camera frames {frames} ({frames / span:.1f}/s); "
          f"payload {sum(len(e.data) for e in entries) / 1e6:.1f} MB")
    print(f"  {'compression':<12} {'MB/min':>8} {'vs none':>8} {'write s':>8}")
    base = None
    for comp in ("none", "lz4", "zstd"):
        path = folder / f"demo-{comp}.mcap"
        t0 = time.perf_counter()
        w = SessionWriter(path, compression=comp)
        for e in entries:
            w.write(w.channel(e.topic, e.retained, e.encoding), e.log_time, e.publish_time, e.data, e.sequence)
        w.close()
        wt = time.perf_counter() - t0
        mb = path.stat().st_size / 1e6 * 60 / span
        base = base or mb
        print(f"  {comp:<12} {mb:>8.1f} {mb / base:>8.3f} {wt:>8.2f}")


def replay_timing(seconds: float, folder: Path) -> None:
    broker, port = start_mosquitto(folder)
    try:
        path = folder / "timing.mcap"
        w = SessionWriter(path)
        rnd = random.Random(3)
        n = int(seconds * 30)
        for i in range(n):
            data = encode(FrameMessage(source="cam", seq=i, width=640, height=480, encoding=Encoding.JPEG,
                                       data=rnd.randbytes(50_000)))
            w.add_received("ferhal/frames/cam", data, False, T0 + int(i * 1e9 / 30))
        w.close()
        arrivals: list[float] = []
        sub = mqtt.Client(callback_api_version=CallbackAPIVersion.VERSION2)
        sub.on_socket_open = _no_delay
        ready = threading.Event()
        sub.on_connect = lambda c, *a: c.subscribe("ferhal/#")
        sub.on_subscribe = lambda *a: ready.set()
        sub.on_message = lambda c, u, m: arrivals.append(time.monotonic())
        sub.connect("127.0.0.1", port)
        sub.loop_start()
        ready.wait(10)
        pub = mqtt.Client(callback_api_version=CallbackAPIVersion.VERSION2)
        pub.on_socket_open = _no_delay
        pub.connect("127.0.0.1", port)
        pub.loop_start()
        r = Replayer(str(path), lambda t, d, ret: pub.publish(t, d, retain=ret))
        r.run(threading.Event())
        time.sleep(1.0)
        sub.loop_stop()
        pub.loop_stop()
        late = sorted(abs(e) * 1e3 for e in r.errors)
        print(f"replay timing: {n} frames of 50 kB at 30 fps ({seconds:g} s) through mosquitto")
        p99 = late[int(0.99 * (len(late) - 1))]
        print(f"  publish vs schedule:   p50 {statistics.median(late):.3f} ms  p99 {p99:.3f} ms  max {late[-1]:.3f} ms")
        if len(arrivals) == n:
            sched = [i / 30 for i in range(n)]
            raw = [(a - arrivals[0]) - s for a, s in zip(arrivals, sched, strict=True)]
            offset = statistics.median(raw)
            err = sorted(abs(x - offset) * 1e3 for x in raw)
            print(f"  arrival vs schedule:   median offset {offset * 1e3:.3f} ms (constant: the first arrival's own "
                  f"delay); jitter around it p50 {statistics.median(err):.3f} ms  p99 "
                  f"{err[int(0.99 * (len(err) - 1))]:.3f} ms  max {err[-1]:.3f} ms")
        else:
            print(f"  subscriber got {len(arrivals)} of {n}")
    finally:
        broker.terminate()
        broker.wait(10)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000, help="frames in the throughput run (default 3000)")
    ap.add_argument("--size", type=int, default=50_000, help="bytes per frame (default 50000)")
    ap.add_argument("--seconds", type=float, default=20.0, help="seconds of stream for size and timing (default 20)")
    ap.add_argument("--quick", action="store_true", help="small runs (default off)")
    ap.add_argument("--no-demo", action="store_true", help="skip the demo recording (default off)")
    args = ap.parse_args()
    if args.quick:
        args.frames, args.seconds = 500, 5.0
    with tempfile.TemporaryDirectory(prefix="ferhal-bench-record-") as tmp:
        folder = Path(tmp)
        throughput(args.frames, args.size, folder)
        size_per_minute(args.seconds, folder)
        if not args.no_demo:
            demo_size(args.seconds, folder)
        replay_timing(args.seconds, folder)


if __name__ == "__main__":
    main()
