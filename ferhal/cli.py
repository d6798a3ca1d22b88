"""``ferhal COMMAND ...``: the umbrella command; each subcommand lives in its own module."""

from __future__ import annotations

import importlib
import sys

#: subcommand -> (module with ``main(argv) -> int``, one-line summary)
COMMANDS: dict[str, tuple[str, str]] = {
    "encode": ("ferhal.codec_cli", "build a protocol v1 message and print its bytes (hex, framed)"),
    "decode": ("ferhal.codec_cli", "decode protocol v1 bytes (hex, bare or framed) and print the message"),
    "run": ("ferhal.topology.cli", "start one node of a deployment described in a topology file"),
    "demo": ("ferhal.demo", "the whole scenario on one machine, hardware-free"),
}


def usage() -> str:
    """The list of subcommands."""
    lines = ["usage: ferhal COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<8} {summary}" for name, (_, summary) in COMMANDS.items()]
    lines += ["", "ferhal COMMAND --help shows a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch to the subcommand named by the first argument."""
    args = sys.argv[1:] if argv is None else list(argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0 if args else 2
    if args[0] == "--version":
        from ferhal import __version__

        print(f"ferhal {__version__}")
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"ferhal: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(COMMANDS[name][0])
    except ModuleNotFoundError as exc:
        print(f"ferhal: command {name!r} is not available in this installation ({exc})", file=sys.stderr)
        return 1
    return int(module.main([name, *rest]))


if __name__ == "__main__":
    sys.exit(main())
