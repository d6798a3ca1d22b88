"""Every console script of pyproject and each of its subcommands: ``--version``, defaults in help, plain text."""

from __future__ import annotations

import contextlib
import importlib
import io
import re
import subprocess
import sys
import tomllib
from importlib.metadata import entry_points
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SCRIPTS: dict[str, str] = PYPROJECT["project"]["scripts"]
VERSION: str = PYPROJECT["project"]["version"]
DRIVERS = sorted(ep.name for ep in entry_points(group="ferhal.drivers"))

#: reST that must not reach a terminal: inline literals and roles such as :func:`x`
REST = re.compile(r"``|:[a-z]+:`")
#: an option line of argparse's help: two spaces, the invocation, then (after 2+ spaces) its help
OPTION = re.compile(r"^  (-[^ ].*?)(?:\s{2,}(.*))?$")


def run_in_process(script: str, argv: list[str]) -> tuple[int, str]:
    """Call the console script's entry point with ``argv``; (exit status, stdout)."""
    module, func = SCRIPTS[script].split(":")
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        try:
            code = getattr(importlib.import_module(module), func)(argv)
        except SystemExit as exc:
            code = exc.code
    return int(code or 0), out.getvalue()


def subcommands(text: str) -> list[str]:
    """Subcommand names a help page lists: argparse's ``{a,b}`` in the usage, or a dispatcher's list."""
    usage = text.split("\n\n", 1)[0]
    names = re.findall(r"\{([a-z0-9,-]+)\}\s*\.\.\.", usage)
    if names:
        return names[0].split(",")
    listed = re.search(r"\n(?:command|device)s:\n((?:  \S.*\n?)+)", text)
    return [line.split()[0] for line in listed.group(1).splitlines()] if listed else []


def pages() -> list[tuple[str, list[str]]]:
    """(script, argv prefix) for every command and subcommand, found by walking the help pages."""
    found: list[tuple[str, list[str]]] = []

    def walk(script: str, prefix: list[str], depth: int) -> None:
        found.append((script, prefix))
        if depth > 2:
            return
        code, text = run_in_process(script, [*prefix, "--help"])
        for name in subcommands(text):
            walk(script, [*prefix, name], depth + 1)

    for script in SCRIPTS:
        walk(script, [], 0)
    found += [("ferhal-drive", [name]) for name in DRIVERS] + [("ferhal-broker", ["passwd"])]
    return found


PAGES = pages()


def test_the_walk_reaches_every_subcommand() -> None:
    # oracle: the commands the README and pyproject name
    names = {" ".join([s, *p]) for s, p in PAGES}
    for expected in ("ferhal pub expression", "ferhal pub status", "ferhal status", "ferhal encode frame",
                     "ferhal decode", "ferhal demo", "ferhal run", "ferhal-mock icub-face", "ferhal-mock led-board",
                     "ferhal-model info", "ferhal-drive icub", "ferhal-broker", "ferhal-echo", "ferhal-link"):
        assert expected in names, sorted(names)


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_each_console_script_prints_the_package_version(script: str) -> None:
    exe = Path(sys.executable).with_name(script)
    r = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout == f"{script} {VERSION}\n"


@pytest.mark.parametrize(("script", "prefix"), PAGES, ids=[" ".join([s, *p]) for s, p in PAGES])
def test_every_command_has_version_and_help_naming_each_default(script: str, prefix: list[str]) -> None:
    code, out = run_in_process(script, [*prefix, "--version"])
    assert code == 0 and out.strip().endswith(f" {VERSION}"), out
    assert out.startswith(f"{script} ")
    code, text = run_in_process(script, [*prefix, "--help"])
    assert code == 0 and text.startswith("usage: "), text
    assert not REST.search(text), f"reST markup in help: {REST.search(text).group(0)!r} in\n{text}"
    assert "--version" in text
    lines = text.splitlines()
    for i, line in enumerate(lines):
        m = OPTION.match(line)
        if not m:
            continue
        invocation, help_text = m.group(1), m.group(2) or ""
        j = i + 1
        while j < len(lines) and lines[j].startswith("   "):  # options start at column 2, their help deeper
            help_text += " " + lines[j].strip()
            j += 1
        takes_value = any(" " in form for form in invocation.split(", "))
        if takes_value:
            assert "default" in help_text.lower() or "(required" in help_text, (
                f"{' '.join([script, *prefix])}: option {invocation!r} does not name its default: {help_text!r}"
            )


def test_the_helper_strips_rest_and_names_defaults() -> None:
    import argparse

    from ferhal.clihelp import finish, plain

    assert plain("``ferhal COMMAND``: see :func:`~ferhal.connect` and :class:`ferhal.Expression`") == (
        "ferhal COMMAND: see connect and ferhal.Expression"
    )
    p = finish(argparse.ArgumentParser(prog="t", description="``x`` y"))
    p.add_argument("--a", type=int, default=3, help="an int")
    p.add_argument("--b", help="a text")
    p.add_argument("--c", required=True, help="needed")
    p.add_argument("--d", type=float, default=2.0, help="given (default 2)")
    p.add_argument("--e", type=int, default=9600, help="speed (9600)")
    text = p.format_help()
    assert "an int (default 3)" in text and "a text (default none)" in text
    assert "needed (required)" in text and "(default 2) (default" not in text and "speed (default 9600)\n" in text
    assert "``" not in text and "x y" in text
    err = io.StringIO()
    with contextlib.redirect_stderr(err), pytest.raises(SystemExit) as exc:
        p.parse_args(["--a", "x"])
    assert exc.value.code == 2
    assert err.getvalue() == "t: argument --a: invalid int value: 'x' (see t --help)\n"
