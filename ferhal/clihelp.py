"""What every ferhal command line shares: ``--version``, help that names each default, plain text, one-line errors.

Each tool builds its ``argparse`` parser as it likes and passes it through :func:`finish` once
(``return finish(p)``); subcommand parsers are reached through the parser's subparsers.
"""

from __future__ import annotations

import argparse
import re
import sys
from typing import Any, NoReturn

#: reST roles (``:func:`x```, ``:class:`~a.B```) and inline literals (````x````), as docstrings write them
_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`(~?)([^`]*)`")
_LITERAL = re.compile(r"``([^`]*)``")
#: what to do when no broker answers, appended to the tool's one-line reason
UNREACHABLE_HINT = "start one with ferhal-broker (or mosquitto), or point --broker at any MQTT URL, mqtt://host:port"


def version() -> str:
    """The installed package's version (importlib.metadata), else the source tree's ``ferhal.__version__``."""
    try:
        from importlib.metadata import PackageNotFoundError
        from importlib.metadata import version as dist_version

        return dist_version("ferhal")
    except (ImportError, PackageNotFoundError):
        from ferhal import __version__

        return __version__


def plain(text: str | None) -> str | None:
    """``text`` without reST markup: roles become their target's last name, inline literals their content."""
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    return _LITERAL.sub(r"\1", text)


def default_text(action: argparse.Action) -> str | None:
    """How an option's help names its default, or None when it needs nothing (switches, positionals, already said)."""
    help_text = action.help or ""
    if (
        action.help == argparse.SUPPRESS
        or not action.option_strings
        or action.nargs == 0
        or "default" in help_text.lower()
        or "%(default)" in help_text
    ):
        return None
    if action.required:
        return "(required)"
    others = getattr(action, "_one_of_required", None)
    if others:
        return f"(required unless {' or '.join(others)} is given)"
    value = action.default
    if value is None or value == argparse.SUPPRESS or (isinstance(value, list | tuple) and not value):
        shown = "none"
    elif isinstance(value, list | tuple):
        shown = " ".join(str(v) for v in value)
    else:
        shown = str(value)
    return f"(default {shown})"


class HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, with each option's default named where the help text does not say it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        extra = default_text(action)
        if extra is None:
            return text
        extra = extra.replace("%", "%%")
        bare = "(" + extra.removeprefix("(default ")  # "line speed (9600)" becomes "line speed (default 9600)"
        if extra.startswith("(default ") and bare in text:
            return text.replace(bare, extra, 1)
        return f"{text} {extra}" if text else extra


def _one_line_error(parser: argparse.ArgumentParser) -> Any:
    def error(message: str) -> NoReturn:
        parser.exit(2, f"{parser.prog}: {message} (see {parser.prog} --help)\n")

    return error


def parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """``parser`` and every subcommand parser under it, depth first."""
    found = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):  # aliases map to the same parser
                found += parsers(sub)
    return found


def finish(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give ``parser`` and its subcommands ``--version``, defaults in help, plain text and one-line errors."""
    for p in parsers(parser):
        p.formatter_class = HelpFormatter
        p.description = plain(p.description)
        p.epilog = plain(p.epilog)
        p.error = _one_line_error(p)  # type: ignore[method-assign]
        for group in p._mutually_exclusive_groups:
            if group.required:  # "(default none)" would be noise: one of them must be given
                for action in group._group_actions:
                    action._one_of_required = [  # type: ignore[attr-defined]
                        a.option_strings[-1] for a in group._group_actions if a is not action and a.option_strings
                    ]
        for action in p._actions:
            if isinstance(action.help, str):
                action.help = plain(action.help)
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:
                    choice.help = plain(choice.help)
        if "--version" not in p._option_string_actions:
            p.add_argument("--version", action="version", version=f"{p.prog} {version()}",
                           help="print the version and exit")
    return parser


def print_version(prog: str) -> int:
    """For commands without an argparse parser of their own (``ferhal``, ``ferhal-mock``)."""
    print(f"{prog} {version()}", file=sys.stdout)
    return 0
