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
}


def main(argv: list[str] | None = None) -> int:
    """Dispatch to the subcommand named by the first argument."""
    args = sys.argv[1:] if argv is None else list(argv)
    if args[:1] == ["--version"]:
        from ferhal import __version__

        print(f"ferhal {__version__}")
        return 0
    return dispatch("ferhal", COMMANDS, args, pass_name=True)


if __name__ == "__main__":
    sys.exit(main())
