"""Every code example in README.md runs as written (issue 11 §2): docs that drift from the code fail here.

The convention (also in the README's Development section):

- Every ```python, ```sh, ```bash and ```console block runs, unless the line right before its fence is
  ``<!-- not-runnable: REASON -->``, for real hardware, another host, an install, data that cannot be
  obtained, or more than 30 s of run time (a daemon that runs until stopped). Synopses are ```text.
- Each block runs in a network namespace of its own, where this test has started ``ferhal-broker`` on the
  default address, 127.0.0.1:1883: a block needs no ``--broker`` and ``ferhal.connect("mqtt://127.0.0.1:1883")``
  works. ``FERHAL_BROKER`` holds the same URL. When the block ends, every process it left runs is killed.
- A Python block runs as a script (``python block.py``) in an empty temporary folder: it must not depend on
  the working directory (bundled files come from ``importlib.resources``). A shell block runs under
  ``bash -euo pipefail`` in a temporary view of the repository root (links to its folders), as a user would
  after the Quick start; ``cmd &`` runs a command in the background. ``console`` blocks run their ``$ `` lines.
- Each block has 30 s; all together must stay within 90 s (``BUDGET_S``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
RUN_LANGS = {"python", "sh", "bash", "console"}
NOT_RUNNABLE = re.compile(r"<!--\s*not-runnable:\s*(?P<reason>[^>]*?)\s*-->")
BLOCK_S = 30.0
BUDGET_S = 90.0
FENCE = re.compile(r"^```(?P<lang>[\w-]*)[^\n]*\n(?P<body>.*?)^```[ \t]*$", re.S | re.M)
#: what a not-runnable block's reason must be about (DECISIONS, "README examples")
REASONS = ("hardware", "host", "install", "data", "30 s", "until stopped")


def readme_blocks(text: str) -> list[tuple[int, str, str, str | None]]:
    """(line, language, code, not-runnable reason or None) for every fenced block of the given Markdown."""
    out = []
    for m in FENCE.finditer(text):
        line = text.count("\n", 0, m.start()) + 1
        before = text[: m.start()].rstrip("\n").rsplit("\n", 1)[-1]
        marker = NOT_RUNNABLE.search(before)
        out.append((line, m.group("lang"), m.group("body"), marker.group("reason") if marker else None))
    return out


BLOCKS = [b for b in readme_blocks(README.read_text(encoding="utf-8")) if b[1] in RUN_LANGS]
RUNNABLE = [b for b in BLOCKS if b[3] is None]
_spent: list[float] = []

# Runs inside the namespace: loopback up, a broker on the default port, then the block, all under one timeout.
RUNNER = r"""
set -u
"$(command -v ip || echo /usr/sbin/ip)" link set lo up || { echo "test_readme: cannot bring up loopback" >&2; exit 97; }
ferhal-broker --host 127.0.0.1 --port 1883 -q > "$FERHAL_README_TMP/broker.log" 2>&1 &
for _ in $(seq 1 200); do
    (exec 3<>/dev/tcp/127.0.0.1/1883) 2>/dev/null && break
    sleep 0.05
done
cd "$FERHAL_README_CWD"
"$@"
"""


def _namespace_prefix() -> list[str]:
    """unshare: a new network namespace (its own free 127.0.0.1:1883) and PID namespace (nothing outlives it)."""
    unshare = shutil.which("unshare")
    if unshare is None:
        pytest.fail("the README test needs unshare (Debian package util-linux) for its network namespaces")
    prefix = [unshare, "--net", "--pid", "--fork", "--kill-child"]
    if os.getuid() != 0:
        prefix[1:1] = ["--user", "--map-root-user"]
    return prefix


def _checkout_view(tmp: Path) -> Path:
    """A folder of links to the repository root's entries: root-relative paths work, outputs land here."""
    view = tmp / "root"
    view.mkdir()
    for entry in REPO.iterdir():
        if entry.name in {".git", "tests"} or entry.name.startswith(".venv"):
            continue
        (view / entry.name).symlink_to(entry)
    return view


def _console_script(code: str) -> str:
    return "\n".join(line[2:] for line in code.splitlines() if line.startswith("$ "))


def test_readme_has_examples_and_marks_are_justified() -> None:
    assert len(RUNNABLE) >= 10, [b[0] for b in RUNNABLE]
    for line, _lang, _code, reason in BLOCKS:
        if reason is not None:
            assert any(r in reason for r in REASONS), (
                f"README.md:{line}: not-runnable reason {reason!r} is none of: real hardware, another host, "
                f"an install, data that cannot be obtained, more than 30 s / runs until stopped")


@pytest.mark.parametrize(("line", "lang", "code", "reason"), RUNNABLE, ids=[f"README.md:{b[0]}" for b in RUNNABLE])
def test_readme_block_runs(line: int, lang: str, code: str, reason: str | None, tmp_path: Path) -> None:
    work = tmp_path / "empty"
    work.mkdir()
    if lang == "python":
        script = tmp_path / "block.py"
        script.write_text(code, encoding="utf-8")
        cmd, cwd = [sys.executable, str(script)], work
    else:
        script = tmp_path / "block.sh"
        script.write_text(_console_script(code) if lang == "console" else code, encoding="utf-8")
        cmd, cwd = ["bash", "-euo", "pipefail", str(script)], _checkout_view(tmp_path)
    bindir = str(Path(sys.executable).parent)
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env.update(PATH=f"{bindir}:{env.get('PATH', '/usr/bin:/bin')}", FERHAL_BROKER="mqtt://127.0.0.1:1883",
               FERHAL_README_TMP=str(tmp_path), FERHAL_README_CWD=str(cwd), HOME=str(tmp_path),
               PYTHONUNBUFFERED="1")
    t0 = time.monotonic()
    try:
        r = subprocess.run([*_namespace_prefix(), "bash", "-c", RUNNER, "runner", *cmd], env=env, cwd=cwd,
                           capture_output=True, text=True, timeout=BLOCK_S)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"README.md:{line}: {lang} block still running after {BLOCK_S:g} s "
                    f"(end it, or mark it <!-- not-runnable: ... -->):\n{exc.stdout}\n{exc.stderr}")
    finally:
        _spent.append(time.monotonic() - t0)
    assert r.returncode == 0, (f"README.md:{line}: {lang} block exited {r.returncode}\n--- block\n{code}"
                               f"--- stdout\n{r.stdout[-3000:]}\n--- stderr\n{r.stderr[-3000:]}")
    assert "Traceback" not in r.stderr, f"README.md:{line}:\n{r.stderr[-3000:]}"
    assert sum(_spent) <= BUDGET_S, f"README blocks took {sum(_spent):.0f} s together, more than {BUDGET_S:g} s"


def test_marker_and_fence_parsing() -> None:
    text = ("intro\n\n```python\nprint(1)\n```\n\n<!-- not-runnable: real hardware (/dev/ttyACM0) -->\n"
            "```sh\nferhal-drive icub --port /dev/ttyACM0\n```\n\n```text\nferhal-fer [--model M]\n```\n")
    blocks = readme_blocks(text)
    assert [(b[0], b[1], b[3]) for b in blocks] == [
        (3, "python", None), (8, "sh", "real hardware (/dev/ttyACM0)"), (12, "text", None)]
    assert blocks[0][2] == "print(1)\n"
    assert _console_script("$ ferhal --version\nferhal 0.1.0\n$ echo hi\n") == "ferhal --version\necho hi"
