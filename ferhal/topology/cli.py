"""``ferhal run TOPOLOGY --node NAME [--set VAR=VALUE ...]``: start one machine's part of a deployment."""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from ferhal.clihelp import finish
from ferhal.errors import FerhalError

from .model import load_topology, parse_set_options


def build_parser() -> argparse.ArgumentParser:
    """The ``ferhal run`` argument parser."""
    p = argparse.ArgumentParser(prog="ferhal run", description=__doc__.splitlines()[0])
    p.add_argument("topology", help="the deployment's TOML file")
    p.add_argument("--node", required=True, help="which node of the file this machine is")
    p.add_argument("--set", action="append", default=[], metavar="VAR=VALUE",
                   help="set a variable declared in [vars] (repeatable), e.g. --set cam_source=pepper")
    p.add_argument("--broker", default=None, help="override the file's broker URL")
    p.add_argument("--dry-run", action="store_true", help="validate and print what would run, then exit")
    p.add_argument("--seconds", type=float, default=None, help="stop after this many seconds")
    p.add_argument("-v", "--verbose", action="store_true")
    p.add_argument("-q", "--quiet", action="store_true")
    return finish(p)


def main(argv: list[str]) -> int:
    """Entry from ``ferhal``: argv[0] is ``run``."""
    args = build_parser().parse_args(argv[1:])
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    from .runner import NodeRunner

    try:
        topo = load_topology(args.topology, parse_set_options(args.set))
        if args.broker:
            from dataclasses import replace

            topo = replace(topo, broker=args.broker)
        runner = NodeRunner(topo, args.node, quiet=args.quiet)
        if args.dry_run:
            print(f"{topo.path}: node {args.node} ({runner.node.description or 'no description'})")
            print(f"broker {topo.broker}; variables {topo.variables}")
            for line in runner.plan():
                print("  " + line)
            return 0
    except FerhalError as exc:
        print(f"ferhal run: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum: int, _frame: object) -> None:
        runner.stop_event.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        return runner.run(args.seconds)
    except FerhalError as exc:
        print(f"ferhal run: cannot start node {args.node}: {exc}", file=sys.stderr)
        return 1
