"""ferhal-drive NAME: the generic driver node, expressions from the bus in, a robot face out.

The driver is found by name in the ``ferhal.drivers`` entry-point group; the loop
(:func:`run_driver_node`) is the same for every robot and reports the driver's status on the bus.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
from dataclasses import dataclass

from ferhal.bus import Bus, BusError, check_node, check_pattern
from ferhal.bus.cli import (
    WAIT_RETRY,
    add_common_arguments,
    add_heartbeat_argument,
    add_wait_argument,
    broker_error,
    connect_bus,
    fail,
    setup_logging,
    stop_on_signals,
)
from ferhal.bus.status import clip, describe
from ferhal.clihelp import finish
from ferhal.drivers import Driver, DriverPlugin, available_drivers, load_plugin
from ferhal.errors import ConfigError
from ferhal.protocol import ExpressionMessage, State
from ferhal.protocol.errors import FerhalError
from ferhal.shown import ShownPublisher, robot_name

PROG = "ferhal-drive"
log = logging.getLogger("ferhal.drive")

#: how long the loop waits for a message before it looks at the driver's status again
STATUS_POLL = 0.5
#: expressions waiting for a slow driver; beyond this the oldest are dropped (and counted by the bus)
QUEUE_SIZE = 100


@dataclass
class NodeStats:
    """What one run of the node loop did."""

    shown: int = 0
    skipped: int = 0
    errors: int = 0
    status_changes: int = 0


def _driver_status(driver: Driver) -> tuple[int, str]:
    """The driver's (state, detail); a driver whose status itself fails is at fault."""
    try:
        state, detail = driver.status
        return int(state), str(detail or "")
    except Exception as exc:
        return 2, clip(f"driver status failed: {type(exc).__name__}: {exc}")


def run_driver_node(
    driver: Driver,
    bus: Bus,
    topic: str,
    stop_event: threading.Event,
    *,
    poll: float = STATUS_POLL,
    queue_size: int = QUEUE_SIZE,
    shown: ShownPublisher | None = None,
) -> NodeStats:
    """Show every expression arriving on ``topic`` until ``stop_event`` is set; publish status changes.

    Bad payloads are logged and counted by the bus; other message kinds and driver exceptions
    are logged and skipped. The node's status follows ``driver.status`` (checked after every
    message and every ``poll`` seconds).
    """
    stats = NodeStats()
    last: tuple[int, str] | None = None

    def report() -> None:
        nonlocal last
        state, detail = _driver_status(driver)
        now = (state, clip(detail))
        if now != last:
            try:
                bus.set_status(*now)
            except FerhalError as exc:
                log.error("cannot publish status %s: %s", describe(*now), exc)
                return
            log.log(logging.WARNING if state == State.FAULT else logging.INFO, "status %s", describe(*now))
            last = now
            stats.status_changes += 1

    with bus.messages(topic, maxsize=queue_size) as stream:
        report()  # after subscribing: "online" means listening
        while not stop_event.is_set():
            item = stream.get(timeout=poll)
            if item is not None:
                got_topic, message = item
                if not isinstance(message, ExpressionMessage):
                    stats.skipped += 1
                    log.warning("skipping a %s message on %r: only expressions are shown",
                                type(message).__name__, got_topic)
                else:
                    try:
                        driver.show(message.category)
                        stats.shown += 1
                        if shown is not None:  # what the robot shows now, retained (ferhal/shown/<robot>)
                            shown.publish(message, driver)
                    except Exception as exc:
                        stats.errors += 1
                        log.error("driver failed to show %s: %s: %s", message.category.name.lower(),
                                  type(exc).__name__, exc)
            elif stream.closed:
                break
            report()
    return stats


def _pre_parser() -> argparse.ArgumentParser:
    """Finds NAME (and tolerates every common flag) before the driver's own options are known."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("name", nargs="?")
    p.add_argument("--broker")
    p.add_argument("--topic")
    p.add_argument("--node")
    p.add_argument("--wait", action="store_true")
    p.add_argument("--heartbeat")
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.add_argument("-q", "--quiet", action="count", default=0)
    return p


def build_parser(plugin: type[DriverPlugin] | None = None) -> argparse.ArgumentParser:
    """The ferhal-drive command line, with the plugin's own options when it is known."""
    names = ", ".join(sorted(available_drivers())) or "none installed"
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Drive a robot face from expression messages on the bus.",
        epilog=f"drivers: {names}. `{PROG} NAME --help` lists a driver's own options.",
    )
    p.add_argument("name", metavar="NAME", help="driver name (entry point in group ferhal.drivers)")
    add_common_arguments(p)
    default_topic = plugin.default_topic if plugin is not None else "the driver's default"
    p.add_argument("--topic", help=f"expression topic to follow (default {default_topic})")
    p.add_argument("--node", help="node name on the bus, for ferhal/status/<node> (default NAME-driver)")
    add_wait_argument(p, "the broker and the driver's device")
    add_heartbeat_argument(p)
    if plugin is not None:
        plugin.add_arguments(p)
    return finish(p)


def open_waiting(plugin: type[DriverPlugin], args: argparse.Namespace, bus: Bus, stop: threading.Event,
                 *, wait: bool, retry: float = WAIT_RETRY) -> Driver | None:
    """Open the driver; with ``wait``, retry every ``retry`` s (saying so once, as a fault status).

    A ConfigError is never retried. Returns None when ``stop`` is set while waiting.
    """
    said = False
    while True:
        try:
            return plugin.open_from_args(args)
        except ConfigError:
            raise
        except Exception as exc:  # the driver's own error, whatever its class
            if not wait:
                raise
            if not said:
                detail = clip(f"waiting for the device (--wait), retrying every {retry:g} s: {exc}")
                log.warning("status %s", describe(State.FAULT, detail))
                bus.set_status(State.FAULT, detail)
                said = True
        if stop.wait(retry):
            return None


def main(argv: list[str] | None = None) -> int:
    """Run ferhal-drive; 0 after a clean stop, 2 for a configuration error, 1 when it cannot start."""
    argv = list(sys.argv[1:] if argv is None else argv)
    pre, _rest = _pre_parser().parse_known_args(argv)
    if pre.name is None or pre.name.startswith("-"):
        build_parser().parse_args(argv)  # prints usage (or --help) and exits
        return 2
    try:
        plugin = load_plugin(pre.name)
    except FerhalError as exc:
        return fail(PROG, exc, 2)
    except Exception as exc:  # a broken entry point (e.g. the class it names does not exist)
        return fail(PROG, f"driver {pre.name!r} cannot be loaded: {type(exc).__name__}: {exc}")
    args = build_parser(plugin).parse_args(argv)
    try:
        plugin.check_args(args)  # what argparse cannot check alone (a port's scheme against the allow-list)
    except ConfigError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    setup_logging(args)
    topic = args.topic or plugin.default_topic
    node = args.node or f"{plugin.name}-driver"
    with stop_on_signals() as stop:
        try:
            check_pattern(topic)
            check_node(node)
            bus = connect_bus(args.broker, node, wait=args.wait, stop=stop, log=log, heartbeat=args.heartbeat)
        except ConfigError as exc:
            return fail(PROG, exc, 2)
        except BusError as exc:
            return fail(PROG, broker_error(exc))
        if bus is None:
            return 0  # stopped while waiting for the broker
        with bus:
            try:
                driver = open_waiting(plugin, args, bus, stop, wait=args.wait)
            except ConfigError as exc:
                return fail(PROG, f"cannot open driver {plugin.name!r}: {exc}", 2)
            except Exception as exc:  # the driver's own error, whatever its class: a one-line reason
                return fail(PROG, f"cannot open driver {plugin.name!r}: {exc}", 1)
            if driver is None:
                return 0  # stopped while waiting for the device
            with driver:
                log.info("%s: showing expressions from %r on %s as node %r", plugin.name, topic, bus.url, node)
                shown = ShownPublisher(bus, robot_name(topic, plugin.name))
                stats = run_driver_node(driver, bus, topic, stop, shown=shown)
            log.info("stopped: %d shown, %d skipped, %d driver errors", stats.shown, stats.skipped, stats.errors)
    return 0


if __name__ == "__main__":
    sys.exit(main())
