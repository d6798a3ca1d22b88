"""``ferhal record | replay | info | report``: the command-line shell around ferhal.record's modules."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from collections import Counter
from typing import Any

from ferhal.clihelp import finish
from ferhal.errors import ConfigError

from .format import SessionError

DEFAULT_TOPICS = ["ferhal/#"]
_UNITS = {"": 1, "B": 1, "K": 1 << 10, "KB": 1 << 10, "M": 1 << 20, "MB": 1 << 20, "G": 1 << 30, "GB": 1 << 30}


def parse_size(text: str) -> int:
    """``1GB``, ``512M``, ``4096``: bytes (binary units)."""
    t = text.strip().upper()
    num = t.rstrip("KMGB")
    unit = t[len(num):]
    try:
        value = float(num)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a size (e.g. 1GB, 512MB)") from None
    if unit not in _UNITS or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a size (e.g. 1GB, 512MB)")
    return int(value * _UNITS[unit])


def _stop_on_signals(stop: threading.Event) -> None:
    def handler(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


# --------------------------------------------------------------------------- record

def record_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ferhal record", description="Record bus messages to an MCAP file (Ctrl-C stops and closes it).")
    p.add_argument("topics", nargs="*", metavar="TOPIC",
                   help="MQTT topic filters to record (default ferhal/#; add '$SYS/#' for the broker's own)")
    p.add_argument("-o", "--output", metavar="FILE", help="the MCAP file to write (required unless --recover)")
    p.add_argument("--broker", default=None, metavar="URL", help="broker URL (default mqtt://127.0.0.1:1883)")
    p.add_argument("--split-size", type=parse_size, default=None, metavar="SIZE",
                   help="start a new file (NAME-001.mcap, ...) past this size, e.g. 1GB (default no split)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default none)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                   help="chunk compression (default zstd)")
    p.add_argument("--chunk-size", type=parse_size, default=1 << 20, metavar="SIZE",
                   help="close a chunk past this many bytes (default 1MB)")
    p.add_argument("--flush-interval", type=float, default=0.5, metavar="S",
                   help="close the chunk in progress at least this often: a crash loses at most this (default 0.5)")
    p.add_argument("--status-every", type=float, default=1.0, metavar="S",
                   help="seconds between status lines on stderr (default 1)")
    p.add_argument("-q", "--quiet", action="store_true", help="no status lines, only the final one (default off)")
    p.add_argument("--recover", metavar="FILE",
                   help="instead of recording: rewrite a damaged recording's whole chunks as a complete file "
                        "(-o, default FILE.recovered.mcap)")
    return finish(p)


def record_main(argv: list[str]) -> int:
    args = record_parser().parse_args(argv)
    if args.recover:
        return _recover(args)
    if not args.output:
        print("ferhal record: -o FILE is required (the MCAP file to write)", file=sys.stderr)
        return 2
    if args.duration is not None and not args.duration > 0:
        print(f"ferhal record: --duration {args.duration}: must be positive", file=sys.stderr)
        return 2
    if not args.flush_interval > 0:
        print(f"ferhal record: --flush-interval {args.flush_interval}: must be positive", file=sys.stderr)
        return 2
    from ferhal.bus.topics import check_pattern
    from ferhal.bus.url import DEFAULT_URL, parse_url

    from .recorder import Recorder, RecordError, print_status, status_line
    from .writer import SessionWriter

    topics = args.topics or DEFAULT_TOPICS
    try:
        for t in topics:
            if not t.startswith("$"):
                check_pattern(t)
        url = parse_url(args.broker or DEFAULT_URL)
    except (ConfigError, ValueError) as exc:
        print(f"ferhal record: {exc}", file=sys.stderr)
        return 2
    if hasattr(signal, "SIGXFSZ"):  # a file-size limit is then an EFBIG error we can report, not a kill
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    from ferhal import __version__

    try:
        writer = SessionWriter(args.output, compression=args.compression, chunk_size=args.chunk_size,
                               split_size=args.split_size,
                               metadata={"broker": f"{url.host}:{url.port}", "topics": " ".join(topics),
                                         "ferhal": __version__, "started": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                                         time.gmtime())})
    except OSError as exc:
        print(f"ferhal record: cannot create {args.output}: {exc.strerror}", file=sys.stderr)
        return 2
    rec = Recorder(url, topics, writer, flush_interval=args.flush_interval)
    stop = threading.Event()
    _stop_on_signals(stop)
    t0 = time.monotonic()
    prev: Counter[str] = Counter()
    last = [t0]

    def tick() -> None:
        now = time.monotonic()
        print_status(sys.stderr, status_line(rec.counts, writer, now - t0, prev, now - last[0]))
        last[0] = now

    try:
        rec.connect()
    except RecordError as exc:
        writer.abandon()
        for p in writer.paths:  # nothing was recorded: leave no empty file behind
            p.unlink(missing_ok=True)
        print(f"ferhal record: {exc}", file=sys.stderr)
        return 1
    try:
        if not args.quiet:
            print(f"ferhal record: recording {' '.join(topics)} from {url} to {writer.path}", file=sys.stderr)
        rec.run(stop, duration=args.duration, tick=None if args.quiet else tick, tick_every=args.status_every)
    except RecordError as exc:
        writer.abandon()
        if sys.stderr.isatty():
            sys.stderr.write("\n")
        print(f"ferhal record: {exc}", file=sys.stderr)
        return 1
    if sys.stderr.isatty() and not args.quiet:
        sys.stderr.write("\n")
    dropped = sum(rec.counts.dropped.values())
    files = ", ".join(str(p) for p in writer.paths)
    line = (f"ferhal record: wrote {files}: {writer.messages} messages, {writer.payload_bytes} payload bytes, "
            f"{time.monotonic() - t0:.1f} s")
    if writer.raw_messages:
        line += f", {writer.raw_messages} not protocol v1 (kept raw)"
    if dropped:
        line += f"; DROPPED {dropped} messages (the disk could not keep up)"
    print(line, file=sys.stderr)
    return 0


def _recover(args: argparse.Namespace) -> int:
    from .recover import recover

    try:
        r = recover(args.recover, args.output, compression=args.compression)
    except SessionError as exc:
        print(f"ferhal record: {exc}", file=sys.stderr)
        return 1
    lost = r.input_bytes - r.kept_bytes
    how = f"; the last {lost} bytes were unreadable ({r.stopped})" if r.stopped else " (it was complete)"
    print(f"ferhal record: recovered {r.messages} messages from {args.recover} into {r.out}{how}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------- replay

def replay_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ferhal replay", description="Publish a recorded session again, with its original timing.")
    p.add_argument("file", metavar="FILE", help="the MCAP file")
    p.add_argument("--broker", default=None, metavar="URL", help="broker URL (default mqtt://127.0.0.1:1883)")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor: 2.0 twice as fast (default 1.0)")
    p.add_argument("--loop", action="store_true", help="start again at the end until Ctrl-C (default off)")
    p.add_argument("--topics", nargs="+", default=None, metavar="FILTER",
                   help="replay only topics matching these MQTT filters (default all)")
    p.add_argument("--remap", action="append", default=[], metavar="FROM=TO",
                   help="publish topic FROM (or FROM/...) as TO (repeatable; default none)")
    p.add_argument("--start", type=float, default=None, metavar="S",
                   help="skip the first S seconds of the session (default 0)")
    p.add_argument("--end", type=float, default=None, metavar="S", help="stop at S seconds into it (default the end)")
    p.add_argument("--restamp", action="store_true",
                   help="move each message's stamp to the replay's clock, keeping its age (default keep stamps)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines (default off)")
    return finish(p)


def replay_main(argv: list[str]) -> int:
    args = replay_parser().parse_args(argv)
    from ferhal.bus import connect
    from ferhal.bus.client import BusError

    from .reader import Reader
    from .replay import Replayer, parse_remap

    try:
        remap = parse_remap(args.remap)
        Reader(args.file)  # a missing file is said before connecting
    except (ConfigError, SessionError) as exc:
        print(f"ferhal replay: {exc}", file=sys.stderr)
        return 2
    try:
        from ferhal.bus.url import DEFAULT_URL

        client = connect(args.broker or DEFAULT_URL)
    except (BusError, ConfigError) as exc:
        print(f"ferhal replay: {exc}", file=sys.stderr)
        return 1
    def publish(topic: str, data: bytes, retain: bool) -> None:
        client.publish(topic, data, qos=0, retain=retain)  # bytes as recorded

    def progress(elapsed: float, total: float, sent: int) -> None:
        pct = 100.0 * elapsed / total if total > 0 else 100.0
        line = f"replay {elapsed:6.1f} / {total:.1f} s ({min(pct, 100.0):3.0f} %), {sent} messages"
        if sys.stderr.isatty():
            sys.stderr.write("\r\x1b[K" + line)
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    stop = threading.Event()
    _stop_on_signals(stop)
    try:
        rp = Replayer(args.file, publish, rate=args.rate, topics=args.topics, remap=remap, start=args.start,
                      end=args.end, restamp=args.restamp)
        sent = rp.run(stop, loop=args.loop, progress=None if args.quiet else progress)
    except ConfigError as exc:
        print(f"ferhal replay: {exc}", file=sys.stderr)
        return 2
    except SessionError as exc:
        print(f"ferhal replay: {exc}", file=sys.stderr)
        return 1
    finally:
        client.flush(timeout=10)
        client.close()
    if sys.stderr.isatty() and not args.quiet:
        sys.stderr.write("\n")
    print(f"ferhal replay: sent {sent} messages from {args.file}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------- info

def info_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="ferhal info", description="Say what a recorded session holds.")
    p.add_argument("file", metavar="FILE", help="the MCAP file")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table (default off)")
    args = finish(p).parse_args(argv)
    from .info import format_info, summarize

    try:
        info = summarize(args.file)
    except SessionError as exc:
        print(f"ferhal info: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    if info["damage"]:
        print(f"ferhal info: {args.file} is damaged or incomplete ({info['damage']})", file=sys.stderr)
        return 1
    return 0


# --------------------------------------------------------------------------- report

def report_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="ferhal report", description="Draw a session: expression timelines, latency, fps (PNG + HTML).")
    p.add_argument("file", metavar="FILE", help="the MCAP file")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the pictures and index.html")
    args = finish(p).parse_args(argv)
    from .report import write_report

    try:
        index = write_report(args.file, args.output)
    except SessionError as exc:
        print(f"ferhal report: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"ferhal report: cannot write to {args.output}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"ferhal report: wrote {index}", file=sys.stderr)
    return 0


MAINS = {"record": record_main, "replay": replay_main, "info": info_main, "report": report_main}


def main(argv: list[str]) -> int:
    """``argv[0]`` names the subcommand (ferhal's dispatcher passes it)."""
    try:
        import mcap  # noqa: F401
        import zstandard  # noqa: F401
    except ImportError as exc:
        print(f"ferhal {argv[0]}: needs the record extra ({exc.name} is missing): pip install 'ferhal[record]'",
              file=sys.stderr)
        return 2
    return MAINS[argv[0]](argv[1:])
