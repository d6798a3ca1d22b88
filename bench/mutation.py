"""A small mutation runner for ferhal's pure cores: swap one operator or constant, run that module's tests.

Why not mutmut: mutmut 3 copies the tree into ``mutants/`` and then imports the code under test from
there, but ferhal's packages are symlinks (``ferhal/protocol -> ../protocol``) resolved through an
editable install, so the tests kept importing the unmutated tree ("could not find any test case for
any mutant", after 225 s spent mutating every file under the source paths). This runner copies the
checkout (symlinks kept) once, writes each mutant into the copy, and runs the module's tests with
the copy first on ``PYTHONPATH``: the in-place import of DECISIONS ("Tests, timing and CI").

Run: ``python bench/mutation.py --budget SECONDS [--module M ...] [--json FILE] [--survivors-of FILE]``. A mutant is
*killed* when its tests fail (or time out), *survived* when they pass, *equivalent* when it is listed
in bench/mutation_equivalent.toml with the reason no test can tell it apart.
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: module name -> (source file, test files run against each mutant)
MODULES: dict[str, tuple[str, list[str]]] = {
    "protocol.framing": ("protocol/framing.py", ["protocol/test_framing.py", "protocol/test_framing_bounds.py",
                                                 "protocol/test_vectors.py"]),
    # the literal-oracle tests first: with -x, most mutants then fail within a second
    "protocol.codec": ("protocol/codec.py", ["protocol/test_codec_strong.py", "protocol/test_vectors.py",
                                             "protocol/test_messages.py", "protocol/test_shown.py"]),
    "protocol.cbor": ("protocol/cbor.py", ["protocol/test_cbor_strong.py", "protocol/test_vectors.py",
                                           "protocol/test_messages.py", "protocol/test_shown.py"]),
    "icub.core": ("drivers/icub_face_serial/core.py", ["icub/test_core.py", "icub/test_core_strong.py"]),
    "icub.commands": ("drivers/icub_face_serial/commands.py", ["icub/test_core.py", "icub/test_core_strong.py"]),
    "pepper.core": ("drivers/pepper_leds/core.py", ["pepper/test_core.py", "pepper/test_core_strong.py"]),
    "pepper.palette": ("drivers/pepper_leds/palette.py", ["pepper/test_core.py", "pepper/test_core_strong.py"]),
    "fer.smoothing": ("ferhal/fer/smoothing.py", ["fer/test_rules.py", "fer/test_maths_strong.py"]),
    "fer.ensemble": ("ferhal/fer/ensemble.py", ["fer/test_rules.py", "fer/test_maths_strong.py"]),
    "fer.scaling": ("ferhal/fer/scaling.py", ["fer/test_rules.py", "fer/test_maths_strong.py"]),
    "broker.topics": ("ferhal/broker/topics.py", ["broker/test_topics.py"]),
    "broker.sessions": ("ferhal/broker/sessions.py", ["broker/test_sessions.py"]),
    "broker.codec": ("ferhal/broker/codec.py", ["broker/test_codec_strong.py", "broker/test_codec.py"]),
}

_CMP_SWAP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
             ast.NotEq: ast.Eq, ast.In: ast.NotIn, ast.NotIn: ast.In, ast.Is: ast.IsNot, ast.IsNot: ast.Is}
_BIN_SWAP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.FloorDiv: ast.Mult,
             ast.Mod: ast.FloorDiv, ast.BitAnd: ast.BitOr, ast.BitOr: ast.BitAnd, ast.LShift: ast.RShift,
             ast.RShift: ast.LShift, ast.BitXor: ast.BitOr}
_SYM = {ast.Lt: "<", ast.LtE: "<=", ast.Gt: ">", ast.GtE: ">=", ast.Eq: "==", ast.NotEq: "!=", ast.In: "in",
        ast.NotIn: "not in", ast.Is: "is", ast.IsNot: "is not", ast.Add: "+", ast.Sub: "-", ast.Mult: "*",
        ast.Div: "/", ast.FloorDiv: "//", ast.Mod: "%", ast.BitAnd: "&", ast.BitOr: "|", ast.LShift: "<<",
        ast.RShift: ">>", ast.BitXor: "^", ast.And: "and", ast.Or: "or"}


@dataclass(frozen=True)
class Mutant:
    """One small change: where (line), what (a stable description), and the mutated source."""

    line: int
    what: str
    source: str

    @property
    def key(self) -> str:
        return f"{self.line}: {self.what}"


def _skip_nodes(tree: ast.AST) -> set[int]:
    """Nodes never mutated: docstrings, f-string parts, type annotations, ``__all__``."""
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr | ast.arg) or (isinstance(node, ast.AnnAssign)):
            for sub in ast.walk(node.annotation if isinstance(node, ast.AnnAssign) else node):
                skip.add(id(sub))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.returns is not None:
            skip.update(id(sub) for sub in ast.walk(node.returns))
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            skip.update(id(sub) for sub in ast.walk(node))
    return skip


def mutants(source: str) -> Iterator[Mutant]:
    """Every single-point mutant of ``source``: comparison, arithmetic and boolean operators swapped,
    integer constants moved by one, True/False flipped, ``not`` removed."""
    tree = ast.parse(source)
    skip = _skip_nodes(tree)
    nodes = [n for n in ast.walk(tree) if id(n) not in skip]
    for index, node in enumerate(nodes):
        options: list[tuple[str, object]] = []
        if isinstance(node, ast.Compare):
            for k, op in enumerate(node.ops):
                if type(op) in _CMP_SWAP:
                    options.append((f"{_SYM[type(op)]} -> {_SYM[_CMP_SWAP[type(op)]]}", ("cmp", k)))
        elif isinstance(node, ast.BinOp) and type(node.op) in _BIN_SWAP:
            options.append((f"{_SYM[type(node.op)]} -> {_SYM[_BIN_SWAP[type(node.op)]]}", ("bin",)))
        elif isinstance(node, ast.BoolOp):
            other = ast.Or if isinstance(node.op, ast.And) else ast.And
            options.append((f"{_SYM[type(node.op)]} -> {_SYM[other]}", ("bool",)))
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            options.append(("not x -> x", ("not",)))
        elif isinstance(node, ast.Constant) and type(node.value) is bool:
            options.append((f"{node.value} -> {not node.value}", ("flip",)))
        elif isinstance(node, ast.Constant) and type(node.value) is int:
            options.append((f"{node.value} -> {node.value + 1}", ("int", 1)))
            if node.value != 0:
                options.append((f"{node.value} -> {node.value - 1}", ("int", -1)))
        for what, how in options:
            mutated = copy.deepcopy(tree)
            target = [n for n in ast.walk(mutated) if id(n) not in _skip_ids_of(mutated)][index]
            _apply(target, how)
            yield Mutant(getattr(node, "lineno", 0), what, ast.unparse(mutated))


_SKIP_CACHE: dict[int, set[int]] = {}


def _skip_ids_of(tree: ast.AST) -> set[int]:
    if id(tree) not in _SKIP_CACHE:
        _SKIP_CACHE.clear()
        _SKIP_CACHE[id(tree)] = _skip_nodes(tree)
    return _SKIP_CACHE[id(tree)]


def _apply(node: ast.AST, how: tuple) -> None:
    kind = how[0]
    if kind == "cmp":
        node.ops[how[1]] = _CMP_SWAP[type(node.ops[how[1]])]()  # type: ignore[attr-defined]
    elif kind == "bin":
        node.op = _BIN_SWAP[type(node.op)]()  # type: ignore[attr-defined]
    elif kind == "bool":
        node.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()  # type: ignore[attr-defined]
    elif kind == "not":
        node.op = ast.UAdd()  # type: ignore[attr-defined]  # +x keeps x's truth for bools and ints
    elif kind == "flip":
        node.value = not node.value  # type: ignore[attr-defined]
    elif kind == "int":
        node.value = node.value + how[1]  # type: ignore[attr-defined]


def _copy_tree(dest: Path) -> None:
    ignore = shutil.ignore_patterns(".git", ".venv*", "mutants", "__pycache__", "*.onnx", ".ci", "firmware")
    shutil.copytree(ROOT, dest, symlinks=True, ignore=ignore)


def _run_tests(copy_root: Path, tests: list[str], timeout: float) -> tuple[bool, float]:
    """Run the tests against the copy; True if they passed. A timeout counts as a failure (killed)."""
    env = dict(os.environ, PYTHONPATH=str(copy_root), PYTHONDONTWRITEBYTECODE="1",
               HYPOTHESIS_PROFILE=os.environ.get("HYPOTHESIS_PROFILE", "default"))
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-x", "-q", "--no-header", "-p", "no:randomly",
           *tests]
    start = time.monotonic()
    try:
        rc = subprocess.run(cmd, cwd=copy_root / "tests", env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, timeout=timeout).returncode
    except subprocess.TimeoutExpired:
        return False, time.monotonic() - start
    return rc == 0, time.monotonic() - start


def _equivalents() -> dict[str, dict[str, str]]:
    path = ROOT / "bench" / "mutation_equivalent.toml"
    if not path.exists():
        return {}
    return {m: {k: v for k, v in entries.items()} for m, entries in tomllib.loads(path.read_text()).items()}


def _import_name(rel: str) -> str:
    """The import name of a source file, through pyproject's package-dir mapping."""
    for folder, package in (("drivers/icub_face_serial/", "ferhal.drivers.icub_face_serial."),
                            ("drivers/pepper_leds/", "ferhal.drivers.pepper_leds."), ("protocol/", "ferhal.protocol."),
                            ("ferhal/", "ferhal.")):
        if rel.startswith(folder):
            return package + rel[len(folder):-3].replace("/", ".")
    raise ValueError(rel)


def run_module(name: str, copy_root: Path, deadline: float, progress: bool = False,
               only: set[str] | None = None) -> dict:
    """Run every mutant of module ``name`` until ``deadline`` (time.monotonic); return the tally.

    With ``progress``, each mutant's verdict is printed to stderr as soon as it is known; with ``only``, just the
    mutants whose "LINE: WHAT" labels it holds are run (to re-check the survivors of an earlier run)."""
    rel, tests = MODULES[name]
    tests = [t for t in tests if (copy_root / "tests" / t).exists()]
    target = copy_root / rel
    original = target.read_text(encoding="utf-8")
    # the copy must be what the tests import
    module = _import_name(rel)
    probe = subprocess.run([sys.executable, "-c", f"import {module} as m; print(m.__file__)"],
                           cwd=copy_root / "tests", env=dict(os.environ, PYTHONPATH=str(copy_root)),
                           capture_output=True, text=True)
    if not probe.stdout.strip().startswith(str(copy_root)):
        raise SystemExit(f"bench/mutation.py: {name} imports from {probe.stdout.strip() or probe.stderr!r}, "
                         f"not from the copy {copy_root}: mutants would not be tested")
    ok, base_time = _run_tests(copy_root, tests, timeout=600)
    if not ok:
        raise SystemExit(f"bench/mutation.py: {name}: the unmutated tests fail ({' '.join(tests)}); fix them first")
    equivalent = _equivalents().get(name, {})
    tally: dict = {"module": name, "tests": tests, "baseline_s": round(base_time, 1), "killed": 0, "survived": [],
                   "equivalent": [], "not_run": 0, "total": 0}
    all_mutants = [m for m in mutants(original) if only is None or m.key in only]
    tally["total"] = len(all_mutants)
    try:
        for m in all_mutants:
            if time.monotonic() > deadline:
                tally["not_run"] += 1
                continue
            target.write_text(m.source, encoding="utf-8")
            passed, took = _run_tests(copy_root, tests, timeout=max(30.0, 5 * base_time))
            if not passed:
                tally["killed"] += 1
            elif m.key in equivalent:
                tally["equivalent"].append(f"{m.key}  ({equivalent[m.key]})")
            else:
                tally["survived"].append(m.key)
            if progress:
                verdict = "killed" if not passed else "equivalent" if m.key in equivalent else "SURVIVED"
                print(f"  {name} line {m.key}: {verdict} ({took:.1f} s)", file=sys.stderr, flush=True)
    finally:
        target.write_text(original, encoding="utf-8")
    return tally


def main(argv: list[str] | None = None) -> int:
    """Mutate the chosen modules within the budget and print killed / survived / equivalent per module."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=float, required=True, help="seconds for the whole run (no default)")
    ap.add_argument("--module", action="append", choices=sorted(MODULES),
                    help="a module to mutate (repeatable; default: all, the budget shared in order)")
    ap.add_argument("--json", help="also write the tallies to this file (default: none)")
    ap.add_argument("--only", action="append", metavar="'LINE: WHAT'",
                    help="run only this mutant (its label as printed, repeatable; default: every mutant)")
    ap.add_argument("--progress", action="store_true", help="print each mutant's verdict to stderr as it is known")
    ap.add_argument("--survivors-of", metavar="JSON",
                    help="run only the mutants that survived in this earlier --json file (default: every mutant)")
    args = ap.parse_args(argv)
    chosen = args.module or list(MODULES)
    if args.survivors_of and args.only:
        ap.error("--only and --survivors-of choose the mutants two ways: give one")
    only: dict[str, set[str]] = {}
    if args.survivors_of:
        earlier = json.loads(Path(args.survivors_of).read_text(encoding="utf-8"))
        only = {t["module"]: set(t["survived"]) for t in earlier}
        chosen = [m for m in chosen if m in only]
    start = time.monotonic()
    results = []
    with tempfile.TemporaryDirectory(prefix="ferhal-mutation-") as tmp:
        copy_root = Path(tmp) / "ferhal"
        _copy_tree(copy_root)
        for i, name in enumerate(chosen):
            share = (args.budget - (time.monotonic() - start)) / (len(chosen) - i)
            selected = only.get(name) if only else set(args.only) if args.only else None
            t = run_module(name, copy_root, time.monotonic() + max(share, 0.0), args.progress, selected)
            results.append(t)
            tested = t["killed"] + len(t["survived"])
            score = 100.0 * t["killed"] / tested if tested else 0.0
            print(f"{name}: {t['total']} mutants, killed {t['killed']}, survived {len(t['survived'])}, "
                  f"equivalent {len(t['equivalent'])}, not run {t['not_run']} "
                  f"({score:.0f} % of non-equivalent run mutants killed; tests {t['baseline_s']} s each)", flush=True)
            for s in t["survived"]:
                print(f"    survived  {t['module']} line {s}", flush=True)
            for s in t["equivalent"]:
                print(f"    equivalent {t['module']} line {s}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
