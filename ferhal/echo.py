"""ferhal-echo: subscribe to topics and print each decoded message on one line (or as JSON)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections import defaultdict
from typing import Any, TextIO

from ferhal.bus import BusError, MessageStream, check_pattern, connect
from ferhal.bus.cli import add_common_arguments, fail, setup_logging, stop_on_signals
from ferhal.bus.render import error_dict, error_line, to_dict, to_line
from ferhal.errors import ConfigError
from ferhal.protocol import ProtocolError, decode

PROG = "ferhal-echo"
log = logging.getLogger("ferhal.echo")


def build_parser() -> argparse.ArgumentParser:
    """The ferhal-echo command line."""
    p = argparse.ArgumentParser(prog=PROG, description="Decode and print protocol v1 messages from the bus.")
    p.add_argument("topics", nargs="+", metavar="TOPIC", help="topic or filter (+ and # wildcards)")
    add_common_arguments(p)
    p.add_argument("--json", action="store_true", help="one JSON object per line instead of the compact form")
    p.add_argument("--stats", action="store_true",
                   help="print per-topic message rates every --interval seconds instead of the messages")
    p.add_argument("--interval", type=float, default=2.0, metavar="S", help="--stats period (default 2)")
    p.add_argument("--count", type=int, default=0, metavar="N", help="exit after N messages (0: never)")
    return p


#: distinct topics counted per period; the rest share one row (topic names come from the bus)
MAX_TOPICS = 1000
OTHER = "(other topics)"


class Rates:
    """Per-topic counts over one reporting period, for at most ``max_topics`` topics (the rest pooled)."""

    def __init__(self, max_topics: int = MAX_TOPICS) -> None:
        self.max_topics = max_topics
        self.reset(time.monotonic())

    def reset(self, now: float) -> None:
        self.since = now
        self.count: dict[str, int] = defaultdict(int)
        self.size: dict[str, int] = defaultdict(int)
        self.bad: dict[str, int] = defaultdict(int)

    def add(self, topic: str, size: int, ok: bool) -> None:
        if topic not in self.count and len(self.count) >= self.max_topics:
            topic = OTHER
        self.count[topic] += 1
        self.size[topic] += size
        if not ok:
            self.bad[topic] += 1

    def report(self, now: float, as_json: bool) -> list[str]:
        """Lines describing the period just ended (one per topic seen, or one saying nothing came)."""
        span = max(now - self.since, 1e-9)
        topics = sorted(self.count)
        if as_json:
            per = {
                t: {"count": self.count[t], "rate": round(self.count[t] / span, 3),
                    "bytes_per_s": round(self.size[t] / span, 1), "undecodable": self.bad[t]}
                for t in topics
            }
            return [json.dumps({"stats": per, "interval": round(span, 3)})]
        if not topics:
            return [f"stats {span:.1f}s: no messages"]
        return [
            f"stats {span:.1f}s {t}: {self.count[t] / span:.2f} msg/s {self.size[t] / span / 1e3:.1f} kB/s"
            f" ({self.count[t]} msgs, {self.bad[t]} undecodable)"
            for t in topics
        ]


def _show(topic: str, payload: bytes, args: argparse.Namespace, out: TextIO) -> bool:
    """Print one message (or why it did not decode); True if it decoded."""
    try:
        message: Any = decode(payload)
    except ProtocolError as exc:
        ok, reason = False, str(exc)
        if args.json:
            line = json.dumps(error_dict(topic, payload, reason))
        else:
            line = error_line(topic, payload, reason)
    else:
        ok = True
        if args.json:
            line = json.dumps(to_dict(topic, message), ensure_ascii=False)
        else:
            line = to_line(topic, message)
    if not args.stats:
        print(line, file=out, flush=True)
    return ok


def main(argv: list[str] | None = None) -> int:
    """Run ferhal-echo; 0 when stopped by a signal (or --count reached), 1 when it cannot start."""
    args = build_parser().parse_args(argv)
    setup_logging(args, default=logging.WARNING)
    try:
        for t in args.topics:
            check_pattern(t)
        if not 0 < args.interval < float("inf"):  # nan would spin the --stats loop with zero timeouts
            raise ConfigError(f"--interval {args.interval} must be a finite number of seconds > 0")
        bus = connect(args.broker)
    except (ConfigError, BusError) as exc:
        return fail(PROG, exc)
    out = sys.stdout
    stream = MessageStream(maxsize=10000)
    rates = Rates()
    seen = 0
    try:
        with bus, stop_on_signals() as stop:
            for t in args.topics:
                bus.subscribe(t, lambda topic, payload: stream.put((topic, payload)), raw=True)
            log.info("listening on %s at %s", " ".join(args.topics), bus.url)
            next_report = time.monotonic() + args.interval
            while not stop.is_set():
                wait = max(0.0, next_report - time.monotonic()) if args.stats else 0.5
                item = stream.get(timeout=min(wait, 0.5))
                if item is not None:
                    topic, payload = item
                    ok = _show(topic, payload, args, out)
                    if args.stats:  # only --stats reports (and resets) the rates
                        rates.add(topic, len(payload), ok)
                    seen += 1
                    if args.count and seen >= args.count:
                        break
                now = time.monotonic()
                if args.stats and now >= next_report:
                    for line in rates.report(now, args.json):
                        print(line, file=out, flush=True)
                    rates.reset(now)
                    next_report = now + args.interval
    except BrokenPipeError:  # e.g. piped into head
        sys.stderr.close()
        return 0
    if stream.dropped:
        log.warning("dropped %d messages: printing could not keep up", stream.dropped)
    return 0


if __name__ == "__main__":
    sys.exit(main())
