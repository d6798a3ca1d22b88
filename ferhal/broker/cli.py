"""ferhal-broker: run the MQTT broker daemon, or `ferhal-broker passwd FILE USER` to add a user."""

from __future__ import annotations

import argparse
import asyncio
import errno
import getpass
import logging
import signal
import ssl
import sys
import time
from pathlib import Path

from ferhal.clihelp import finish
from ferhal.errors import ConfigError, FerhalError

log = logging.getLogger("ferhal.broker")

#: how long a taken port is retried (a crashed broker's socket may linger a moment), then exit 2
BIND_RETRY_S = 5.0
BIND_RETRY_EVERY_S = 0.25


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="ferhal-broker",
        description="An MQTT 3.1.1 broker (loopback by default). "
        "`ferhal-broker passwd FILE USER` adds or replaces a user in a password file.",
    )
    p.add_argument("--host", help="address to listen on (default 127.0.0.1; 0.0.0.0 for every interface)")
    p.add_argument("--port", type=int, help="plain MQTT port (default 1883; 0 picks a free one)")
    p.add_argument("--config", metavar="FILE", help="TOML config file (see README, broker)")
    p.add_argument("--persistence", metavar="DIR",
                   help="keep retained messages and persistent sessions in DIR, durable before each "
                   "acknowledgement (persistence mode sync; default: in memory only)")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (debug)")
    p.add_argument("-q", "--quiet", action="count", default=0, help="less logging")
    return finish(p)


def _passwd(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="ferhal-broker passwd",
        description="Add or replace USER in the password FILE (scrypt, salted). "
        "The password is read from stdin when it is not a terminal, else prompted.",
    )
    p.add_argument("file")
    p.add_argument("user")
    args = finish(p).parse_args(argv)
    from ferhal.broker.auth import set_password

    if sys.stdin.isatty():
        pw = getpass.getpass(f"password for {args.user}: ")
        if getpass.getpass("again: ") != pw:
            print("ferhal-broker passwd: passwords differ", file=sys.stderr)
            return 2
    else:
        pw = sys.stdin.readline().rstrip("\r\n")
    try:
        set_password(args.file, args.user, pw)
    except FerhalError as exc:
        print(f"ferhal-broker passwd: {exc}", file=sys.stderr)
        return 2
    return 0


async def _serve(broker: object, bridges: list | None = None) -> None:
    from ferhal.broker.server import Broker

    assert isinstance(broker, Broker)
    # handlers first: a SIGTERM that arrives once the port listens must stop cleanly, not kill the process
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await broker.start()
    except OSError:
        await broker.stop()  # a listener that did bind (plain, when TLS failed) lets go before a retry
        raise
    from ferhal.broker.bridge import start_bridges, stop_bridges  # [[bridge]] sections: a hook, see bridge.py

    running = await loop.run_in_executor(None, start_bridges, bridges or [], broker.addresses.get("mqtt"))
    await stop.wait()
    log.info("stopping")
    await loop.run_in_executor(None, stop_bridges, running)
    await broker.stop()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ferhal-broker console script."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["passwd"]:
        return _passwd(argv[1:])
    args = _parser().parse_args(argv)
    level = logging.INFO - 10 * args.verbose + 10 * args.quiet
    logging.basicConfig(
        level=max(logging.DEBUG, min(level, logging.CRITICAL)),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    from ferhal.broker.config import BrokerConfig, load_config
    from ferhal.broker.server import Broker

    try:
        cfg = load_config(args.config) if args.config else BrokerConfig()
        if args.host is not None:
            cfg.host = args.host
        if args.port is not None:
            cfg.port = args.port
        if args.persistence is not None:
            cfg.persistence_path = Path(args.persistence).resolve()
            cfg.persistence_mode = "sync"
        broker = Broker(cfg.validate())
        from ferhal.broker.bridge import load_bridges

        bridges = load_bridges(args.config) if args.config else []
    except ConfigError as exc:
        print(f"ferhal-broker: {exc}", file=sys.stderr)
        return 2
    try:
        import uvloop

        uvloop.install()
    except ImportError:
        pass
    deadline = time.monotonic() + BIND_RETRY_S
    while True:
        try:
            asyncio.run(_serve(broker, bridges))
        except ssl.SSLError as exc:
            print(f"ferhal-broker: TLS certificate/key not usable: {exc}", file=sys.stderr)
            return 1
        except ConfigError as exc:  # a [[bridge]] that cannot reach this broker (bridge.py)
            print(f"ferhal-broker: {exc}", file=sys.stderr)
            return 2
        except OSError as exc:
            if exc.errno != errno.EADDRINUSE:
                print(f"ferhal-broker: cannot listen on {cfg.host}:{cfg.port}: {exc.strerror or exc}", file=sys.stderr)
                return 1
            if time.monotonic() < deadline:
                log.debug("port taken, retrying: %s", exc)
                time.sleep(BIND_RETRY_EVERY_S)
                try:
                    broker = Broker(cfg)  # opens the store again: another broker may have taken it meanwhile
                except ConfigError as err:
                    print(f"ferhal-broker: {err}", file=sys.stderr)
                    return 2
                continue
            ports = [str(p) for p in ([cfg.port] if cfg.plain else []) + ([cfg.tls_port] if cfg.tls_enabled else [])]
            print(f"ferhal-broker: cannot listen on {cfg.host}:{' or '.join(ports)}: address already in use "
                  f"(tried for {BIND_RETRY_S:g} s); another broker or program holds the port: stop it, "
                  "or choose another port with --port", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            pass
        return 0


if __name__ == "__main__":
    sys.exit(main())
