"""What every bus command-line tool shares: --broker, -v/-q, --wait, logging, stop-on-signal, exit codes.

Exit codes (docs/DECISIONS): 2 is a configuration or usage error (never worth a restart), 1 a
runtime failure such as an unreachable broker or a missing device.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any

from ferhal.errors import ConfigError

from .url import DEFAULT_URL

#: exit status of a configuration or usage error, and of a runtime failure
EXIT_CONFIG, EXIT_FAILURE = 2, 1
#: seconds between attempts while --wait waits for a broker
WAIT_RETRY = 2.0
BROKER_HINT = (
    "start one with `ferhal-broker` (or point --broker at any MQTT broker's URL), "
    "or pass --wait to wait for it"
)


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


def add_wait_argument(parser: argparse.ArgumentParser, what: str = "the broker") -> None:
    """Add ``--wait``: wait and retry for ``what`` instead of failing at once (same meaning in every tool)."""
    parser.add_argument(
        "--wait", action="store_true",
        help=f"wait and retry until {what} can be reached, instead of exiting 1 at once (default: fail fast)",
    )


def add_heartbeat_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--heartbeat SECONDS``: how often the node's status is re-published (retained)."""
    from .client import DEFAULT_HEARTBEAT

    parser.add_argument(
        "--heartbeat", type=non_negative_float, default=DEFAULT_HEARTBEAT, metavar="SECONDS",
        help=f"re-publish the node's status every SECONDS, 0 = only on changes (default {DEFAULT_HEARTBEAT:g})",
    )


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a bad value is a usage error, exit 2)."""
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


def non_negative_float(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number >= 0")
    return value


def broker_error(reason: object) -> str:
    """The one line for a broker that cannot be reached: what happened and how to get one."""
    text = str(reason)
    if "cannot reach broker" in text or "did not answer" in text or "cannot resolve" in text:
        return f"{text}; {BROKER_HINT}"
    return text


def connect_bus(
    url: str, node: str | None, *, wait: bool, stop: threading.Event, log: logging.Logger,
    retry: float = WAIT_RETRY, **kwargs: Any,
) -> Any:
    """``ferhal.connect`` once (fail fast), or with ``wait`` again every ``retry`` s until it works or
    ``stop`` is set (None then). ConfigError always propagates; BusError only without ``wait``."""
    from .client import BusError, connect

    said = False
    while True:
        try:
            return connect(url, node=node, **kwargs)
        except ConfigError:
            raise
        except BusError as exc:
            if not wait:
                raise
            if not said:
                log.warning("%s; waiting for it (--wait), retrying every %g s", exc, retry)
                said = True
        if stop.wait(retry):
            return None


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


def fail(prog: str, reason: object, code: int = EXIT_FAILURE) -> int:
    """Print the one-line reason a tool cannot start, and return ``code`` (pass EXIT_CONFIG, 2, for a
    configuration or usage error)."""
    line = " ".join(str(reason).split("\n"))
    print(f"{prog}: {line}", file=sys.stderr)
    return code
