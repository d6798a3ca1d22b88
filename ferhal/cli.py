"""``ferhal COMMAND ...``: the umbrella command; each subcommand lives in its own module."""

from __future__ import annotations

import sys

from ferhal.dispatch import dispatch

#: subcommand -> (module with ``main(argv) -> int``, one-line summary)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("ferhal.demo", "the whole scenario on one machine, hardware-free"),
    "view": ("ferhal.view.cli", "serve a live web page of the cameras, the robots' faces and the nodes"),
    "run": ("ferhal.topology.cli", "start one node of a deployment described in a topology file"),
    "encode": ("ferhal.codec_cli", "build a protocol v1 message and print its bytes (hex, framed)"),
    "decode": ("ferhal.codec_cli", "decode protocol v1 bytes (hex, bare or framed) and print the message"),
    "pub": ("ferhal.pub", "publish one protocol v1 message on the bus (like mosquitto_pub)"),
    "status": ("ferhal.status_cli", "every node's state, detail and age from the bus (like ros2 node list)"),
    "record": ("ferhal.record.cli", "record bus messages to an MCAP file (or --recover a damaged one)"),
    "replay": ("ferhal.record.cli", "publish a recorded session again with its original timing"),
    "info": ("ferhal.record.cli", "what a recorded session holds: duration, topics, counts, rates, gaps"),
    "report": ("ferhal.record.cli", "draw a recorded session: expression timelines, latency, fps (PNG + HTML)"),
}


def main(argv: list[str] | None = None) -> int:
    """Dispatch to the subcommand named by the first argument."""
    args = sys.argv[1:] if argv is None else list(argv)
    return dispatch("ferhal", COMMANDS, args, pass_name=True)


if __name__ == "__main__":
    sys.exit(main())
