"""Read the retained node statuses again and again, each time over a fresh connection (for bench/multihost.py).

A fresh subscriber gets what the broker holds now (as ``ferhal status`` shows it), not what a long-lived
subscriber happened to hear, so the bench can time "every node online again" after a broker restart
without a watcher's own reconnect delay in the figure. One JSON line per read: ``t`` (wall clock, s,
when the broker acknowledged the subscription), ``states`` (node -> [offline/online/fault, the status's
``stamp`` in µs]), or ``error`` when the broker could not be reached. Bounded by ``--reads`` and ``--seconds``.
Run: ``python bench/status_poll.py --broker mqtt://10.77.0.1:1883 [--listen 0.2]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

from ferhal.bus import BusError, connect
from ferhal.protocol import ProtocolError, StatusMessage, decode

PREFIX = "ferhal/status/"


def read_once(url: str, listen: float) -> dict[str, object]:
    """One fresh connection: the retained statuses it is sent within ``listen`` s of the SUBACK."""
    states: dict[str, list[object]] = {}
    lock = threading.Lock()

    def on_status(topic: str, payload: bytes, retained: bool) -> None:
        if not retained or not payload:
            return
        try:
            msg = decode(payload)
        except ProtocolError:
            return
        if isinstance(msg, StatusMessage):
            with lock:
                states[topic[len(PREFIX):]] = [msg.state.name.lower(), msg.stamp]

    try:
        bus = connect(url, timeout=1.0, heartbeat=None)
    except BusError as exc:
        return {"t": time.time(), "error": str(exc)}
    try:
        bus.subscribe(PREFIX + "#", on_status, raw=True, with_retain=True, timeout=1.0)
        t = time.time()
        time.sleep(listen)
    except BusError as exc:
        return {"t": time.time(), "error": str(exc)}
    finally:
        bus.close(timeout=0.5)
    with lock:
        return {"t": t, "states": dict(states)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--broker", required=True, help="the broker's URL")
    ap.add_argument("--listen", type=float, default=0.2, help="seconds to collect retained statuses per read")
    ap.add_argument("--pause", type=float, default=0.05, help="seconds between reads")
    ap.add_argument("--reads", type=int, default=100_000, help="stop after this many reads")
    ap.add_argument("--seconds", type=float, default=3600.0, help="stop after this many seconds")
    args = ap.parse_args()
    end = time.monotonic() + args.seconds
    for _ in range(args.reads):
        if time.monotonic() > end:
            break
        print(json.dumps(read_once(args.broker, args.listen)), flush=True)
        time.sleep(args.pause)
    return 0


if __name__ == "__main__":
    sys.exit(main())
