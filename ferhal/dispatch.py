"""One way for umbrella commands (``ferhal``, ``ferhal-mock``) to hand over to a subcommand's module."""

from __future__ import annotations

import importlib
import sys


def usage(prog: str, commands: dict[str, tuple[str, str]], what: str = "COMMAND") -> str:
    """The list of subcommands with their one-line summaries."""
    from ferhal.clihelp import plain

    lines = [f"usage: {prog} {what} [options]", "", f"{what.lower()}s:"]
    width = max(len(n) for n in commands)
    lines += [f"  {name:<{width}}  {plain(summary)}" for name, (_, summary) in commands.items()]
    lines += ["", "options:", "  -h, --help  show this help message and exit",
              "  --version   print the version and exit", "",
              f"`{prog} {what} --help` describes one {what.lower()}."]
    return "\n".join(lines)


def dispatch(prog: str, commands: dict[str, tuple[str, str]], argv: list[str], *, what: str = "COMMAND",
             pass_name: bool = False) -> int:
    """Import the module named for ``argv[0]`` and return its ``main(...)``.

    ``pass_name`` gives the module ``[name, *rest]`` (one module serving several names),
    else just the rest. Unknown names and missing modules are one-line errors.
    """
    if argv[:1] == ["--version"]:
        from ferhal.clihelp import print_version

        return print_version(prog)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(prog, commands, what))
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in commands:
        print(f"{prog}: unknown {what.lower()} {name!r}\n\n{usage(prog, commands, what)}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(commands[name][0])
    except ImportError as exc:
        print(f"{prog}: {name} is not available in this installation: {exc}", file=sys.stderr)
        return 1
    return int(module.main([name, *rest] if pass_name else rest) or 0)
