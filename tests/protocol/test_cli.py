"""The ``ferhal encode`` / ``ferhal decode`` console commands, run as a user would."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

FERHAL = str(Path(sys.executable).with_name("ferhal"))
SPEC_FRAMED = "02a606010107021b07060a24181e400c0364657372390a010bf93b0366ee00"


def run(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([FERHAL, *args], input=stdin, capture_output=True, text=True, timeout=60)


def test_encode_spec_example() -> None:
    r = run("encode", "expression", "--category", "happy", "--confidence", "0.875", "--source", "esr9",
            "--seq", "7", "--stamp", "1700000000000000", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["framed"] == SPEC_FRAMED and out["bytes"] == 27
    assert out["message"]["category"] == "happy"


def test_decode_framed_from_stdin() -> None:
    r = run("decode", "--framed", "--json", "-", stdin=SPEC_FRAMED + "\n")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["message"]["confidence"] == 0.875


def test_bad_input_is_a_clear_error() -> None:
    r = run("encode", "expression", "--category", "joy")
    assert r.returncode == 2 and "'joy' is not one of" in r.stderr
    r = run("encode", "status", "--state", "online", "--source", "Bad Name")
    assert r.returncode == 2 and "key 3 (source)" in r.stderr
    r = run("decode", "a1")
    assert r.returncode == 1 and "claims 1 pairs" in r.stderr
    r = run("decode", "zz")
    assert r.returncode == 2 and "not hex" in r.stderr
    r = run("decode", "--framed", "0102030400" + SPEC_FRAMED)
    assert r.returncode == 1 and "dropped 1 bad frame" in r.stderr
    r = run("nonsense")
    assert r.returncode == 2 and "unknown command" in r.stderr
