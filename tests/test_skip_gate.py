"""The skip gate of tests/conftest.py: a skip not on the allow-list fails the run; FERHAL_CI_ALLOW_SKIP
allows an area explicitly and says so loudly (DECISIONS, "Skips")."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

CONFTEST = Path(__file__).with_name("conftest.py")


def _tree(tmp: Path) -> Path:
    """A small test tree under tmp/tests with the real conftest and one allowed, one unexpected skip."""
    root = tmp / "tests"
    (root / "fer").mkdir(parents=True)
    (root / "plain").mkdir()
    shutil.copy(CONFTEST, root / "conftest.py")
    # the allow-listed skip: the real ESR-9 weights are not obtainable here
    (root / "fer" / "test_esr9_export.py").write_text(
        "import pytest\n"
        "def test_real_base_file_loads_and_exports():\n"
        "    pytest.skip('real ESR-9 base weights not at /nowhere')\n"
    )
    (root / "plain" / "test_thing.py").write_text(
        "import pytest\n"
        "def test_ok():\n    assert True\n"
        "def test_skips():\n    pytest.skip('mosquitto is not installed')\n"
        "@pytest.mark.xfail(reason='known')\ndef test_xfail():\n    assert False\n"
    )
    (root / "plain" / "test_module_skip.py").write_text(
        "import pytest\npytest.importorskip('no_such_module_here')\ndef test_never():\n    pass\n"
    )
    return root


def _pytest(tmp: Path, *args: str, allow: str | None = None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "FERHAL_CI_ALLOW_SKIP"}
    if allow is not None:
        env["FERHAL_CI_ALLOW_SKIP"] = allow
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", *args],
                          cwd=tmp, env=env, capture_output=True, text=True, timeout=120)


def test_unexpected_skips_fail_the_run_and_allowed_ones_pass(tmp_path: Path) -> None:
    _tree(tmp_path)
    r = _pytest(tmp_path, "tests")
    out = r.stdout + r.stderr
    assert r.returncode == 1, out
    assert "unexpected skip" in out and "mosquitto is not installed" in out, out
    assert "FAILED tests/plain/test_module_skip.py" in out and "no_such_module_here" in out, out  # module-level too
    assert "1 passed" in out and "1 xfailed" in out, out
    # the allow-listed one stays a skip, not a failure
    r = _pytest(tmp_path, "tests/fer")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 skipped" in r.stdout, r.stdout


def test_ci_allow_skip_names_areas_and_says_so(tmp_path: Path) -> None:
    _tree(tmp_path)
    r = _pytest(tmp_path, "tests", allow="plain")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "FERHAL_CI_ALLOW_SKIP=plain" in r.stdout
    assert "3 skipped" in r.stdout, r.stdout  # the ESR-9 one, the plain one, the module
    assert "tests/plain/test_thing.py::test_skips" in r.stdout  # each allowed skip is listed by name
    r = _pytest(tmp_path, "tests", allow="esr9")  # an area that does not cover the unexpected skips
    assert r.returncode == 1, r.stdout
