"""``ferhal run TOPOLOGY --node NAME [--set VAR=VALUE ...]``: start one machine's part of a deployment."""

from __future__ import annotations

import argparse
import logging
import signal
import sys

from ferhal.clihelp import finish
from ferhal.errors import ConfigError, FerhalError

from .model import check_broker_url, load_topology, parse_set_options
from .text import EscapingFormatter, escape

log = logging.getLogger("ferhal.run")


def build_parser() -> argparse.ArgumentParser:
    """The ``ferhal run`` argument parser."""
    p = argparse.ArgumentParser(
        prog="ferhal run",
        description="Start one machine's part of a deployment described in a topology file: check everything, "
        "then run the node's tools and supervise them.",
    )
    p.add_argument("topology", help="the deployment's TOML file")
    p.add_argument("--node", required=True, help="which node of the file this machine is")
    p.add_argument("--set", action="append", default=[], metavar="VAR=VALUE",
                   help="set a variable declared in [vars] (repeatable), e.g. --set cam_source=pepper")
    p.add_argument("--broker", default=None, metavar="URL", help="override the file's broker URL (default: the file's)")
    p.add_argument("--allow-port-scheme", action="append", default=[], metavar="NAME",
                   help="also accept this pyserial URL scheme in drivers' serial ports (repeatable; "
                        "default only device paths, socket://, rfc2217:// and loop://)")
    p.add_argument("--dry-run", action="store_true", help="check everything, print what would run, then exit")
    p.add_argument("--seconds", type=float, default=None, help="stop after this many seconds (default: run until "
                   "SIGINT/SIGTERM)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging (default: info)")
    p.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only, for the children too")
    return finish(p)


def _error(text: str) -> None:
    print(escape(f"ferhal run: {text}"), file=sys.stderr)


def main(argv: list[str]) -> int:
    """Entry from ``ferhal``: argv[0] is ``run``. 0 after a clean stop, 2 for a configuration error, 1 otherwise."""
    args = build_parser().parse_args(argv[1:])
    handler = logging.StreamHandler()
    handler.setFormatter(EscapingFormatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO,
        handlers=[handler],
    )
    from .runner import NodeRunner

    try:
        from ferhal.drivers.options import check_scheme_name

        if args.seconds is not None and not 0 < args.seconds < float("inf"):
            raise ConfigError(f"--seconds {args.seconds}: must be a finite number of seconds > 0")

        schemes = tuple(check_scheme_name(s) for s in args.allow_port_scheme)
        topo = load_topology(args.topology, parse_set_options(args.set))
        if args.broker:
            from dataclasses import replace

            topo = replace(topo, broker=check_broker_url(args.broker, "--broker"))
        runner = NodeRunner(topo, args.node, quiet=args.quiet, allow_port_schemes=schemes)
        if args.dry_run:
            from ferhal.bus.url import _redacted

            print(escape(f"{topo.path}: node {args.node} ({runner.node.description or 'no description'})"))
            shown = {k: _redacted(v) for k, v in topo.variables.items()}  # no passwords in a printed plan
            print(escape(f"broker {_redacted(topo.broker)}; variables {shown}"))
            for line in runner.plan():
                print("  " + line)
            return 0
    except FerhalError as exc:
        _error(str(exc))
        return 2

    def on_signal(signum: int, _frame: object) -> None:
        if not runner.stop_event.is_set():
            log.info("got %s: stopping node %s", signal.Signals(signum).name, args.node)
        runner.stop_signal = signum  # children are stopped with the same signal (Ctrl-C stays Ctrl-C)
        runner.stop_event.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        rc = runner.run(args.seconds)
    except FerhalError as exc:
        _error(f"cannot start node {args.node}: {exc}")
        return 1
    if runner.fatal:
        _error(runner.fatal)
    return rc
