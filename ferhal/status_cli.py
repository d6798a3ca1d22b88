"""``ferhal status``: every node's state, detail and age from the statuses on the bus (like ``ros2 node list``).

Nodes keep their status retained on ``ferhal/status/<node>`` and re-publish it every heartbeat
period (5 s), so listening for one period finds every live node even on brokers that deliver
retained messages only to exact-topic subscribers.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, TextIO

from ferhal.bus.cli import add_common_arguments, setup_logging, stop_on_signals
from ferhal.bus.render import escape
from ferhal.clihelp import UNREACHABLE_HINT, finish
from ferhal.errors import ConfigError
from ferhal.protocol import ProtocolError, State, StatusMessage, decode, now_us

PROG = "ferhal status"
FILTER = "ferhal/status/#"
PREFIX = "ferhal/status/"
#: the nodes' heartbeat period (DECISIONS: statuses re-published retained every 5 s)
HEARTBEAT_S = 5.0
#: nodes shown at most (topic names come from the bus)
MAX_NODES = 4096
#: ANSI: cursor home, clear the screen
CLEAR = "\x1b[H\x1b[2J"
log = logging.getLogger("ferhal.status")


@dataclass(frozen=True)
class Row:
    """One node as shown: its last status, how old it is and whether it is stale."""

    node: str
    message: StatusMessage
    age_s: float
    stale: bool
    retained: bool

    @property
    def state(self) -> str:
        return self.message.state.name.lower()

    def as_dict(self) -> dict[str, Any]:
        m = self.message
        return {"node": self.node, "state": self.state, "detail": m.detail, "age_s": round(self.age_s, 3),
                "stale": self.stale, "source": m.source, "seq": m.seq, "stamp": m.stamp, "retained": self.retained}


class Board:
    """The last status of each node, by topic; pure (the caller passes the time).

    A node's age is the time since it was last heard: since a live message arrived (on this
    machine's clock, so another host's clock offset does not count), or for a retained one,
    since its stamp.
    """

    def __init__(self, max_nodes: int = MAX_NODES) -> None:
        self.max_nodes = max_nodes
        self.latest: dict[str, tuple[StatusMessage, bool, int]] = {}
        self.ignored = 0
        self._lock = threading.Lock()

    def update(self, topic: str, message: Any, retained: bool, now: int) -> str | None:
        """Take one message received at ``now`` (µs since the epoch); the node's name when its state or
        detail changed (or it is new), else None."""
        if not isinstance(message, StatusMessage) or not topic.startswith(PREFIX) or topic == PREFIX:
            self.ignored += 1
            return None
        node = topic[len(PREFIX):]
        with self._lock:
            old = self.latest.get(node)
            if old is None and len(self.latest) >= self.max_nodes:
                self.ignored += 1
                return None
            self.latest[node] = (message, retained, message.stamp if retained else now)
        if old is None or (old[0].state, old[0].detail) != (message.state, message.detail):
            return node
        return None

    def remove(self, topic: str) -> str | None:
        """Forget the node of ``topic`` (its retained status was cleared); its name if it was known."""
        node = topic[len(PREFIX):] if topic.startswith(PREFIX) else None
        with self._lock:
            if node is None or self.latest.pop(node, None) is None:
                return None
        return node

    def rows(self, now: int, stale_s: float) -> list[Row]:
        """Every node, sorted by name; ``now`` in microseconds since the epoch."""
        with self._lock:
            items = sorted(self.latest.items())
        out = []
        for node, (msg, retained, heard) in items:
            age = (now - heard) / 1e6
            out.append(Row(node, msg, age, msg.state != State.OFFLINE and age > stale_s, retained))
        return out


def age_text(seconds: float) -> str:
    """``0.4s``, ``12s``, ``5m03s``, ``2h04m``, ``3d02h``; negative when the sender's clock is ahead."""
    if seconds < 0:
        return "-" + age_text(-seconds)
    if seconds < 10:
        return f"{seconds:.1f}s"
    s = int(seconds)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    if s < 86400:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    return f"{s // 86400}d{s % 86400 // 3600:02d}h"


def table(rows: list[Row]) -> list[str]:
    """The rows as aligned text lines under a header; names and details with control characters escaped."""
    cells = [("NODE", "STATE", "AGE", "DETAIL")]
    for r in rows:
        detail = escape(r.message.detail or "")
        node = escape(r.node)
        if r.message.source != r.node:
            detail = f"{detail} (from {r.message.source})".lstrip()
        cells.append((node, r.state + (" STALE" if r.stale else ""), age_text(r.age_s), detail))
    widths = [max(len(c[i]) for c in cells) for i in range(3)]
    return [f"{a:<{widths[0]}}  {b:<{widths[1]}}  {c:>{widths[2]}}  {d}".rstrip() for a, b, c, d in cells]


def change_line(row: Row) -> str:
    """One plain line for ``--watch`` without a terminal: time, node, state and detail."""
    t = time.strftime("%H:%M:%S")
    detail = escape(row.message.detail or "")
    return f"{t} {escape(row.node)} {row.state}{' STALE' if row.stale else ''} {detail}".rstrip()


def build_parser() -> argparse.ArgumentParser:
    """The ``ferhal status`` command line."""
    p = argparse.ArgumentParser(prog=PROG, description="Show every node's state, detail and age from the "
                                "statuses on ferhal/status/<node>.")
    p.add_argument("--listen", type=float, default=HEARTBEAT_S, metavar="S",
                   help="seconds to listen: one heartbeat period finds every live node, also on brokers that "
                        "keep retained messages from wildcard subscribers (default %(default)s)")
    p.add_argument("--stale", type=float, default=3 * HEARTBEAT_S, metavar="S",
                   help="a node that is not offline and sent nothing for S seconds is marked STALE "
                        "(default %(default)s: three heartbeats)")
    p.add_argument("--watch", action="store_true",
                   help="keep listening: redraw in place on a terminal, else print a line per change")
    p.add_argument("--json", action="store_true", help="one JSON array of nodes instead of the table")
    add_common_arguments(p)
    return finish(p)


def _watch(board: Board, args: argparse.Namespace, stop: threading.Event, changed: list[str],
           lock: threading.Lock, out: TextIO, url: str) -> None:
    """Redraw every second on a terminal; otherwise one line per change (or node turning stale)."""
    tty = out.isatty()
    reported_stale: set[str] = set()
    started = time.monotonic()
    printed_table = False
    while not stop.wait(1.0 if tty else 0.2):
        rows = board.rows(now_us(), args.stale)
        if tty:
            header = f"ferhal status  {url}  {time.strftime('%H:%M:%S')}  (Ctrl-C stops)"
            body = table(rows) if rows else ["(no node statuses yet)"]
            out.write(CLEAR + "\n".join([header, "", *body]) + "\n")
            out.flush()
            continue
        if not printed_table:
            if time.monotonic() - started < args.listen:
                continue
            for line in table(rows):
                print(line, file=out, flush=True)
            printed_table = True
            with lock:
                changed.clear()
            reported_stale = {r.node for r in rows if r.stale}
            continue
        with lock:
            names, changed[:] = set(changed), []
        for gone in sorted(names - {r.node for r in rows}):
            print(f"{time.strftime('%H:%M:%S')} {escape(gone)} gone (its status was cleared)", file=out, flush=True)
            reported_stale.discard(gone)
        for r in rows:
            if r.node in names or (r.stale and r.node not in reported_stale):
                print(change_line(r), file=out, flush=True)
            if r.stale:
                reported_stale.add(r.node)
            else:
                reported_stale.discard(r.node)


def main(argv: list[str]) -> int:
    """Entry from ``ferhal``: 0 with statuses, 1 when there are none or no broker answers, 2 for bad options."""
    args = build_parser().parse_args(argv[1:])
    setup_logging(args, default=logging.WARNING)
    from ferhal.bus import BusError, connect

    for name in ("listen", "stale"):
        value = getattr(args, name)
        if not 0 <= value < float("inf"):
            print(f"{PROG}: --{name} {value}: must be a finite number of seconds >= 0", file=sys.stderr)
            return 2
    try:
        bus = connect(args.broker)
    except ConfigError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    except BusError as exc:
        print(f"{PROG}: {exc}; {UNREACHABLE_HINT}", file=sys.stderr)
        return 1
    board = Board()
    changed: list[str] = []
    lock = threading.Lock()

    def on_status(topic: str, payload: bytes, retained: bool) -> None:
        if not payload:  # an empty retained message clears a status (MQTT 3.1.1 §3.3.1.3): the node is gone
            node = board.remove(topic)
        else:
            try:
                node = board.update(topic, decode(payload), retained, now_us())
            except ProtocolError as exc:
                board.ignored += 1
                log.debug("undecodable status on %r: %s", topic, exc)
                return
        if node is not None:
            with lock:
                if len(changed) < MAX_NODES:
                    changed.append(node)

    out = sys.stdout
    try:
        with bus, stop_on_signals() as stop:
            bus.subscribe(FILTER, on_status, raw=True, with_retain=True)
            if args.watch:
                _watch(board, args, stop, changed, lock, out, str(bus.url))
                return 0
            stop.wait(args.listen)  # Ctrl-C ends the wait early: what came so far is shown
    except BrokenPipeError:
        sys.stderr.close()
        return 0
    rows = board.rows(now_us(), args.stale)
    if not rows:
        print(f"{PROG}: no node statuses on {FILTER} at {bus.url} within {args.listen:g} s: is any ferhal node "
              "running there?", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps([r.as_dict() for r in rows], ensure_ascii=True))
    else:
        for line in table(rows):
            print(line, file=out)
    return 0


if __name__ == "__main__":
    sys.exit(main(["status", *sys.argv[1:]]))
