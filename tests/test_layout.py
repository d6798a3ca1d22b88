"""The checkout imports as it installs (docs/DESIGN.md, Layout): ``pip install .``, ``pip install -e .``, a built
wheel and a Python started in the repository root all import the same module names, from the expected files,
and the wheel holds each module exactly once, under ``ferhal/`` only.

The installs go into temporary folders with ``--no-deps --no-build-isolation`` (fast, offline); the
dependencies come from this test environment's site-packages, without its own copy of ferhal.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SKIP_IN_COPY = {".git", ".venv", ".venv-test", "build", "dist", "tests", "bench", "ferhal-demo", "cache"}

# Prints {module name: resolved origin} for every module under ferhal, walking the packages as imported.
WALK = r"""
import importlib, importlib.util, json, os, pkgutil, site, sys
for p in reversed(json.loads(sys.argv[1])):
    sys.path.insert(0, p)
for d in json.loads(sys.argv[2]):
    site.addsitedir(d)           # processes .pth files: the editable install's finder
sys.path.extend(json.loads(sys.argv[3]))
import ferhal
out = {"ferhal": os.path.realpath(ferhal.__file__)}
for info in pkgutil.walk_packages(ferhal.__path__, "ferhal."):
    spec = importlib.util.find_spec(info.name)
    out[info.name] = os.path.realpath(spec.origin)
print(json.dumps(out))
"""


def _copy_source(dst: Path) -> Path:
    """The checkout without tests, venvs and build output (symlinks kept), so builds never write into it."""
    def ignore(folder: str, names: list[str]) -> set[str]:
        return {n for n in names if n in SKIP_IN_COPY or n.endswith(".egg-info") or n == "__pycache__"}
    shutil.copytree(REPO, dst, symlinks=True, ignore=ignore)
    return dst


def _deps_dir(tmp: Path) -> Path:
    """This environment's site-packages as links, minus ferhal itself (so only the install under test has it)."""
    site = Path(sysconfig.get_paths()["purelib"])
    deps = tmp / "deps"
    deps.mkdir()
    for entry in site.iterdir():
        name = entry.name.lower()
        if name.startswith(("ferhal", "__editable__")) or name.endswith(".pth"):
            continue
        (deps / entry.name).symlink_to(entry)
    return deps


def _pip(*args: str, cwd: Path) -> None:
    # --ignore-installed: pip would otherwise uninstall this environment's own ferhal before a --prefix install
    r = subprocess.run([sys.executable, "-m", "pip", "-q", *args, "--no-deps", "--no-build-isolation",
                        "--disable-pip-version-check", "--no-index"], cwd=cwd, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]


def _walk(deps: Path, first: list[Path] = (), sitedirs: list[Path] = (), cwd: Path | None = None,
          inplace: bool = False) -> dict[str, str]:
    if inplace:  # what a user gets: the interpreter started in the repository root, its own site-packages
        cmd = [sys.executable, "-c", WALK, "[]", "[]", "[]"]
    else:  # -S: no site-packages but the ones given; -P would not matter, cwd is a temporary folder
        cmd = [sys.executable, "-S", "-c", WALK, json.dumps([str(p) for p in first]),
               json.dumps([str(p) for p in sitedirs]), json.dumps([str(deps)])]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONSAFEPATH")}
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


def _under(modules: dict[str, str], root: Path) -> list[str]:
    root_s = str(root.resolve()) + os.sep
    return sorted(n for n, origin in modules.items() if not origin.startswith(root_s))


@pytest.fixture(scope="module")
def installs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    tmp = tmp_path_factory.mktemp("layout")
    src = _copy_source(tmp / "src")
    deps = _deps_dir(tmp)
    wheels = tmp / "wheels"
    _pip("wheel", "-w", str(wheels), str(src), cwd=tmp)
    (wheel,) = wheels.glob("ferhal-*.whl")
    unpacked = tmp / "wheel"
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        zf.extractall(unpacked)
    plain = tmp / "plain"
    _pip("install", "--ignore-installed", "--target", str(plain), str(src), cwd=tmp)
    editable = tmp / "editable"
    _pip("install", "--ignore-installed", "--prefix", str(editable), "-e", str(src), cwd=tmp)
    rel = Path(sysconfig.get_path("purelib", vars={"base": str(editable), "platbase": str(editable)}))
    assert importlib.metadata.distribution("ferhal").locate_file(""), "the test environment lost its ferhal"
    return {
        "src": src, "wheel_names": names,
        "wheel": (_walk(deps, first=[unpacked], cwd=tmp), unpacked),
        "plain": (_walk(deps, first=[plain], cwd=tmp), plain),
        "editable": (_walk(deps, sitedirs=[rel], cwd=tmp), src),
        "inplace": (_walk(deps, cwd=REPO, inplace=True), REPO),
    }


def test_wheel_holds_each_module_once_under_ferhal(installs: dict[str, object]) -> None:
    names: list[str] = installs["wheel_names"]  # type: ignore[assignment]
    assert len(names) == len(set(names))
    tops = {n.split("/", 1)[0] for n in names}
    assert tops == {"ferhal", "ferhal-0.1.0.dist-info"}, tops
    py = [n for n in names if n.endswith(".py")]
    # one file per module: no folder is shipped twice (for example protocol/ beside ferhal/protocol/)
    stems = [n.removesuffix(".py").removesuffix("/__init__") for n in py]
    assert len(stems) == len(set(stems))
    for must in ("ferhal/protocol/codec.py", "ferhal/protocol/ferhal.cddl", "ferhal/protocol/vectors/valid.json",
                 "ferhal/protocol/c/ferhal_proto.c", "ferhal/drivers/icub_face_serial/__init__.py",
                 "ferhal/drivers/pepper_leds/palette.toml", "ferhal/firmware_mocks/icub_face.py",
                 "ferhal/fer/models/mini_xception.onnx", "ferhal/data/demo.toml"):
        assert must in names, must


def test_every_way_imports_the_same_names_from_its_own_files(installs: dict[str, object]) -> None:
    wheel, _ = installs["wheel"]  # type: ignore[misc]
    for must in ("ferhal.protocol.codec", "ferhal.drivers.icub_face_serial", "ferhal.drivers.pepper_leds",
                 "ferhal.firmware_mocks", "ferhal.broker.server", "ferhal.fer.cam", "ferhal.topology.runner"):
        assert must in wheel, must
    for way in ("wheel", "plain", "editable", "inplace"):
        modules, root = installs[way]  # type: ignore[misc]
        assert sorted(modules) == sorted(wheel), (way, set(modules) ^ set(wheel))
        assert _under(modules, root) == [], (way, root)
    # the editable install and the checkout run the top-level folders' files, not copies
    editable, src = installs["editable"]  # type: ignore[misc]
    assert editable["ferhal.protocol.codec"] == str((src / "protocol" / "codec.py").resolve())
    inplace, _ = installs["inplace"]  # type: ignore[misc]
    assert inplace["ferhal.drivers.pepper_leds"] == str(REPO / "drivers" / "pepper_leds" / "__init__.py")


DOC_REF = re.compile(r"[\w./-]*\b(PROTOCOL|HARDWARE|DESIGN|YARP)\.md")
TEXT_SUFFIXES = {".py", ".md", ".toml", ".ini", ".cddl", ".c", ".h", ".txt", ".json", ""}


def _source_files() -> list[Path]:
    out = []
    for path in REPO.rglob("*"):
        rel = path.relative_to(REPO)
        if (rel.parts[0] in {".git", "docs", "build", "dist", "ferhal-demo"} or rel.parts[0].startswith(".venv")
                or any(p.endswith(".egg-info") or p in {"__pycache__", "cache"} for p in rel.parts)):
            continue
        if path.is_file() and not path.is_symlink() and path.suffix in TEXT_SUFFIXES:
            out.append(path)
    return out


def test_every_reference_to_the_contract_documents_points_into_docs() -> None:
    for name in ("PROTOCOL", "HARDWARE", "DESIGN", "YARP"):
        assert (REPO / "docs" / f"{name}.md").is_file(), name
    bad = []
    for path in _source_files():
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue
        for m in DOC_REF.finditer(text):
            if not m.group(0).endswith(f"docs/{m.group(1)}.md") or "shared" in m.group(0):
                line = text.count("\n", 0, m.start()) + 1
                bad.append(f"{path.relative_to(REPO)}:{line}: {m.group(0)}")
    for doc in sorted((REPO / "docs").glob("*.md")):  # the copies in docs/ refer to each other, never to ../shared
        text = doc.read_text(encoding="utf-8")
        bad += [f"docs/{doc.name}: {m.group(0)}" for m in re.finditer(r"\.\./shared/\S*", text)]
    assert bad == [], "\n".join(bad)
