"""ferhal-echo: subscribe to topics and print each decoded message on one line (or as JSON)."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections import defaultdict
from typing import Any, TextIO

from ferhal.bus import BusError, MessageStream, check_pattern, connect
from ferhal.bus.cli import add_common_arguments, fail, setup_logging, stop_on_signals
from ferhal.bus.render import error_dict, error_line, escape, json_line, raw_dict, raw_line, to_dict, to_line
from ferhal.clihelp import UNREACHABLE_HINT, finish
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
    p.add_argument("--raw", action="store_true",
                   help="print payloads as text (or hex) without decoding: for topics that are not protocol v1, "
                        "such as $SYS/#")
    p.add_argument("--stats", action="store_true",
                   help="print per-topic message rates every --interval seconds instead of the messages "
                        "(redrawn in place on a terminal; retained messages are counted apart)")
    p.add_argument("--interval", type=float, default=2.0, metavar="S", help="--stats period (default 2)")
    p.add_argument("--count", type=int, default=0, metavar="N", help="exit after N messages (0: never)")
    return finish(p)


#: distinct topics counted per period; the rest share one row (topic names come from the bus)
MAX_TOPICS = 1000
OTHER = "(other topics)"
#: ANSI: cursor to the start of the line N lines up, then clear to the end of the screen
_UP_AND_CLEAR = "\x1b[{n}F\x1b[J"


class Rates:
    """Per-topic counts over one reporting period, for at most ``max_topics`` topics (the rest pooled).

    Retained messages are stored ones the broker replays on subscribing, not traffic: they are
    counted apart and left out of the rates.
    """

    def __init__(self, max_topics: int = MAX_TOPICS) -> None:
        self.max_topics = max_topics
        self.reset(time.monotonic())

    def reset(self, now: float) -> None:
        self.since = now
        self.count: dict[str, int] = defaultdict(int)
        self.size: dict[str, int] = defaultdict(int)
        self.bad: dict[str, int] = defaultdict(int)
        self.retained: dict[str, int] = defaultdict(int)
        self.rows: set[str] = set()  # the topics counted this period (live or retained)

    def _row(self, topic: str) -> str:
        """The row ``topic`` is counted in; O(1) per message (a set of both tables was built per message)."""
        if topic in self.rows:
            return topic
        if len(self.rows) >= self.max_topics:
            self.rows.add(OTHER)
            return OTHER
        self.rows.add(topic)
        return topic

    def add(self, topic: str, size: int, ok: bool, retained: bool = False) -> None:
        topic = self._row(topic)
        if retained:
            self.retained[topic] += 1
            return
        self.count[topic] += 1
        self.size[topic] += size
        if not ok:
            self.bad[topic] += 1

    def report(self, now: float, as_json: bool) -> list[str]:
        """Lines describing the period just ended (one per topic seen, or one saying nothing came)."""
        span = max(now - self.since, 1e-9)
        topics = sorted(set(self.count) | set(self.retained))
        if as_json:
            per = {
                t: {"count": self.count.get(t, 0), "rate": round(self.count.get(t, 0) / span, 3),
                    "bytes_per_s": round(self.size.get(t, 0) / span, 1), "undecodable": self.bad.get(t, 0),
                    "retained": self.retained.get(t, 0)}
                for t in topics
            }
            return [json_line({"stats": per, "interval": round(span, 3)})]
        if not topics:
            return [f"stats {span:.1f}s: no messages"]
        lines = []
        for t in topics:
            n = self.count.get(t, 0)
            kept = self.retained.get(t, 0)
            line = (f"stats {span:.1f}s {escape(t)}: {n / span:.2f} msg/s {self.size.get(t, 0) / span / 1e3:.1f} kB/s"
                    f" ({n} msgs, {self.bad.get(t, 0)} undecodable)")
            lines.append(line + (f" +{kept} retained" if kept else ""))
        return lines


def render(topic: str, payload: bytes, retained: bool, args: argparse.Namespace) -> tuple[str, bool]:
    """One message as its line (compact, JSON or --raw) and whether it decoded."""
    if args.raw:
        if args.json:
            return json_line(raw_dict(topic, payload, retained)), True
        return raw_line(topic, payload, retained), True
    try:
        message: Any = decode(payload)
    except ProtocolError as exc:
        reason = str(exc)
        if args.json:
            return json_line(error_dict(topic, payload, reason, retained)), False
        return error_line(topic, payload, reason, retained), False
    if args.json:
        return json_line(to_dict(topic, message, retained)), True
    return to_line(topic, message, retained), True


class StatsView:
    """Where --stats reports go: redrawn in place on a terminal, appended as plain lines otherwise."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.tty = out.isatty()
        self.shown = 0

    def show(self, lines: list[str]) -> None:
        text = "\n".join(lines) + "\n"
        if self.tty and self.shown:
            text = _UP_AND_CLEAR.format(n=self.shown) + text
        self.out.write(text)
        self.out.flush()
        self.shown = len(lines)


def main(argv: list[str] | None = None) -> int:
    """Run ferhal-echo; 0 when stopped by a signal (or --count reached), 2 for a bad option, 1 without a broker."""
    args = build_parser().parse_args(argv)
    setup_logging(args, default=logging.WARNING)
    try:
        for t in args.topics:
            check_pattern(t)
        if not 0 < args.interval < float("inf"):  # nan would spin the --stats loop with zero timeouts
            raise ConfigError(f"--interval {args.interval} must be a finite number of seconds > 0")
        if args.count < 0:
            raise ConfigError(f"--count {args.count}: must be 0 (never) or more messages")
        bus = connect(args.broker)
    except ConfigError as exc:
        fail(PROG, exc)
        return 2
    except BusError as exc:
        return fail(PROG, f"{exc}; {UNREACHABLE_HINT}")
    out = sys.stdout
    view = StatsView(out)
    stream = MessageStream(maxsize=10000)
    rates = Rates()
    seen = 0
    try:
        with bus, stop_on_signals() as stop:
            for t in args.topics:
                bus.subscribe(t, lambda topic, payload, retained: stream.put((topic, (payload, retained))),
                              raw=True, with_retain=True)
            log.info("listening on %s at %s", " ".join(escape(t) for t in args.topics), bus.url)
            next_report = time.monotonic() + args.interval
            while not stop.is_set():
                wait = max(0.0, next_report - time.monotonic()) if args.stats else 0.5
                item = stream.get(timeout=min(wait, 0.5))
                if item is not None:
                    topic, (payload, retained) = item
                    line, ok = render(topic, payload, retained, args)
                    if args.stats:  # only --stats reports (and resets) the rates
                        rates.add(topic, len(payload), ok, retained)
                    else:
                        print(line, file=out, flush=True)
                    seen += 1
                    if args.count and seen >= args.count:
                        break
                now = time.monotonic()
                if args.stats and now >= next_report:
                    view.show(rates.report(now, args.json))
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
