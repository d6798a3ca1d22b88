"""What every bus command-line tool shares: --broker and -v/-q, logging setup, stop-on-signal."""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterator

from .url import DEFAULT_URL


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--broker URL`` and ``-v/-q`` (the flags that agree across ferhal tools)."""
    parser.add_argument(
        "--broker",
        default=DEFAULT_URL,
        metavar="URL",
        help=f"broker URL: mqtt://host:port, mqtts://host:port, mqtt://user:pw@host (default {DEFAULT_URL})",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    parser.add_argument("-q", "--quiet", action="count", default=0, help="less log output (-qq: errors only)")


def setup_logging(args: argparse.Namespace, default: int = logging.INFO) -> None:
    """Log to stderr at a level moved by -v/-q from ``default``."""
    level = default - 10 * args.verbose + 10 * args.quiet
    level = min(max(level, logging.DEBUG), logging.CRITICAL)
    logging.basicConfig(
        level=level, stream=sys.stderr, format="%(asctime)s %(name)s %(levelname)s: %(message)s"
    )
    if level > logging.DEBUG:
        logging.getLogger("ferhal.bus.paho").setLevel(max(level, logging.WARNING))


@contextlib.contextmanager
def stop_on_signals(event: threading.Event | None = None) -> Iterator[threading.Event]:
    """Set the event on SIGINT/SIGTERM while inside the block; the old handlers come back after."""
    stop = event or threading.Event()

    def handler(signum: int, frame: object) -> None:
        logging.getLogger("ferhal").info("got %s, stopping", signal.Signals(signum).name)
        stop.set()

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)


def fail(prog: str, reason: object) -> int:
    """Print the one-line reason a tool cannot start, and return its exit status."""
    print(f"{prog}: {reason}", file=sys.stderr)
    return 1
