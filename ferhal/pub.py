"""``ferhal pub KIND --field value ...``: build one protocol v1 message and publish it (like mosquitto_pub)."""

from __future__ import annotations

import argparse
import logging
import sys

from ferhal.bus.cli import add_common_arguments, setup_logging
from ferhal.bus.render import to_line
from ferhal.bus.topics import check_topic, expressions_topic, status_topic
from ferhal.clihelp import UNREACHABLE_HINT, finish
from ferhal.codec_cli import add_expression_arguments, add_header_arguments, add_status_arguments, build_message
from ferhal.errors import ConfigError
from ferhal.protocol import ProtocolError

PROG = "ferhal pub"
log = logging.getLogger("ferhal.pub")


def build_parser() -> argparse.ArgumentParser:
    """The ``ferhal pub`` command line: one subcommand per message kind."""
    ap = argparse.ArgumentParser(prog=PROG, description="Build one protocol v1 message and publish it on the bus.")
    sub = ap.add_subparsers(dest="kind", required=True)
    e = sub.add_parser("expression", help="an expression, for a robot driver to show",
                       description="Publish an expression message on ferhal/expressions/<to>.")
    add_expression_arguments(e)
    e.add_argument("--to", default="esr9", metavar="NAME",
                   help="topic ferhal/expressions/NAME: icub, pepper, ... for one robot's driver, esr9 for the "
                        "model's topic (default %(default)s)")
    add_header_arguments(e, source="ferhal-pub")
    s = sub.add_parser("status", help="a node status, retained", description="Publish a node status on "
                       "ferhal/status/<source>, retained (as a node does).")
    add_status_arguments(s)
    add_header_arguments(s, source="ferhal-pub", aliases=("--node",))
    for p in (e, s):
        p.add_argument("--topic", help="publish here instead (default from --to or --source, docs/PROTOCOL.md §4)")
        p.add_argument("--qos", type=int, choices=(0, 1, 2), default=1,
                       help="MQTT QoS; 1 and 2 wait for the broker's acknowledgement (default %(default)s)")
        p.add_argument("--retain", action=argparse.BooleanOptionalAction, default=None,
                       help="ask the broker to keep it for later subscribers (default on for status, "
                            "off for expressions)")
        p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                       help="seconds to wait for the broker, to connect and to acknowledge (default %(default)s)")
        add_common_arguments(p)
    return finish(ap)


def target(args: argparse.Namespace) -> tuple[str, bool]:
    """(topic, retain) for the parsed arguments; ConfigError for a topic MQTT cannot carry."""
    if args.topic is not None:
        topic = check_topic(args.topic)
    elif args.kind == "status":
        topic = status_topic(args.source)
    else:
        topic = expressions_topic(args.to)
    retain = args.retain if args.retain is not None else args.kind == "status"
    return topic, retain


def main(argv: list[str]) -> int:
    """Entry from ``ferhal``: 0 once published, 2 for a bad value, 1 when the broker is unreachable or silent."""
    args = build_parser().parse_args(argv[1:])
    setup_logging(args, default=logging.WARNING)
    try:
        if not 0 < args.timeout < float("inf"):
            raise ConfigError(f"--timeout {args.timeout}: must be a finite number of seconds > 0")
        message = build_message(args)
        topic, retain = target(args)
        from ferhal.bus import parse_url

        parse_url(args.broker)
    except (ProtocolError, ConfigError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    from ferhal.bus import BusError, connect

    try:
        bus = connect(args.broker, timeout=args.timeout)
    except BusError as exc:
        print(f"{PROG}: {exc}; {UNREACHABLE_HINT}", file=sys.stderr)
        return 1
    except ConfigError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    with bus:
        sent = bus.publish(topic, message, qos=args.qos, retain=retain) and bus.flush(args.timeout)
    if not sent:
        print(f"{PROG}: the broker at {bus.url} did not take the message on {topic!r} within {args.timeout:g} s",
              file=sys.stderr)
        return 1
    log.info("published%s: %s", " (retained)" if retain else "", to_line(topic, message))
    return 0


if __name__ == "__main__":
    sys.exit(main(["pub", *sys.argv[1:]]))
