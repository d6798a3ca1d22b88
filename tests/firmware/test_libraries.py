"""protocol/c for firmware authors: the Arduino library layout, PlatformIO's library.json, the CMake
target, the frames-off build option, and the LED-board image for Cortex-M3 and Cortex-M0+."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from ferhal.protocol.testvectors import load

ROOT = Path(__file__).resolve().parents[2]
PROTO = ROOT / "protocol" / "c"
LIB = ROOT / "firmware" / "arduino" / "ferhal_proto"
STUB = Path(__file__).parent / "arduino_stub"
ARM = ["-mcpu=cortex-m3", "-mthumb", "-Os"]


def run(cmd: list[str], cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=cwd)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc


def tool(name: str, package: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is not installed (Debian package {package}; .ci/run installs it)")
    return path


# ------------------------------------------------------------------ Arduino and PlatformIO


def test_arduino_library_layout() -> None:
    """The Arduino library specification (1.5 format): library.properties with its required fields,
    the sources under src/, each example in examples/NAME/NAME.ino."""
    props = dict(line.split("=", 1) for line in (LIB / "library.properties").read_text().splitlines() if "=" in line)
    for key in ("name", "version", "author", "maintainer", "sentence", "paragraph", "category", "url",
                "architectures"):
        assert props.get(key), f"library.properties lacks {key}"
    assert props["name"] == "ferhal_proto" and props["includes"] == "ferhal_proto.h"
    assert props["category"] in {"Display", "Communication", "Signal Input/Output", "Sensors", "Device Control",
                                 "Timing", "Data Storage", "Data Processing", "Other"}
    for name in ("ferhal_proto.c", "ferhal_proto.h"):  # protocol/c stays the one source
        src = LIB / "src" / name
        assert src.is_symlink() and src.resolve() == (PROTO / name).resolve()
    sketches = sorted(p for p in (LIB / "examples").iterdir() if p.is_dir())
    assert sketches and all((p / f"{p.name}.ino").is_file() for p in sketches)


def test_platformio_library_json() -> None:
    manifest = json.loads((LIB / "library.json").read_text())
    props = dict(line.split("=", 1) for line in (LIB / "library.properties").read_text().splitlines() if "=" in line)
    assert manifest["name"] == props["name"] and manifest["version"] == props["version"]
    assert (LIB / manifest["build"]["srcDir"] / manifest["headers"]).is_file()
    for example in manifest["examples"]:
        assert (LIB / example).is_file()


def test_example_sketch_compiles_and_links_for_cortex_m3(tmp_path: Path) -> None:
    gxx, gcc = tool("arm-none-eabi-g++", "gcc-arm-none-eabi"), tool("arm-none-eabi-gcc", "gcc-arm-none-eabi")
    sketch = LIB / "examples" / "led_board" / "led_board.ino"
    cxx = [gxx, *ARM, "-std=c++11", "-fno-exceptions", "-fno-rtti", "-Wall", "-Wextra", "-Werror",
           "-I", str(STUB), "-I", str(LIB / "src")]
    run([*cxx, "-x", "c++", "-c", str(sketch), "-o", str(tmp_path / "sketch.o")])
    run([*cxx, "-c", str(STUB / "core.cpp"), "-o", str(tmp_path / "core.o")])
    run([gcc, *ARM, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c", str(LIB / "src" / "ferhal_proto.c"),
         "-o", str(tmp_path / "ferhal_proto.o")])
    elf = tmp_path / "sketch.elf"
    run([gxx, *ARM, "--specs=nano.specs", "--specs=nosys.specs", "-Wl,--gc-sections", str(tmp_path / "sketch.o"),
         str(tmp_path / "core.o"), str(tmp_path / "ferhal_proto.o"), "-o", str(elf)])
    symbols = run([tool("arm-none-eabi-nm", "binutils-arm-none-eabi"), str(elf)]).stdout
    for name in ("setup", "loop", "ferhal_encode_framed", "ferhal_deframer_push", "ferhal_decode"):
        assert any(line.split()[-1].startswith((name, f"_Z{len(name)}{name}")) for line in symbols.splitlines()), name


# ------------------------------------------------------------------ CMake and the frames-off option


def _cmake_project(tmp_path: Path, program: str, *options: str) -> Path:
    cmake = tool("cmake", "cmake")
    src = tmp_path / "src"
    src.mkdir()
    (src / "main.c").write_text(program)
    (src / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.13)\nproject(consumer C)\n"
        f"add_subdirectory({PROTO.as_posix()} ferhal_proto)\n"
        "add_executable(consumer main.c)\ntarget_link_libraries(consumer PRIVATE ferhal::proto)\n"
    )
    build = tmp_path / "build"
    run([cmake, "-S", str(src), "-B", str(build), "-DCMAKE_BUILD_TYPE=MinSizeRel", *options])
    run([cmake, "--build", str(build)])
    return build / "consumer"


FRAME_PROGRAM = """
#include <string.h>
#include "ferhal_proto.h"
int main(void)
{
    static const uint8_t px[1] = {7};
    ferhal_message m;
    uint8_t out[64];
    size_t n = 0;
    ferhal_message_init(&m, FERHAL_KIND_FRAME);
    m.source = "cam";
    m.source_len = 3;
    m.u.frame.width = 1;
    m.u.frame.height = 1;
    m.u.frame.encoding = FERHAL_ENC_MONO8;
    m.u.frame.data = px;
    m.u.frame.data_len = 1;
    return strcmp(ferhal_strerror(ferhal_encode(&m, out, sizeof out, &n)), "%s") == 0 ? 0 : 1;
}
"""


def test_cmake_target_builds_and_links(tmp_path: Path) -> None:
    exe = _cmake_project(tmp_path, (PROTO / "tests" / "example.c").read_text())
    assert subprocess.run([str(exe)], timeout=30).returncode == 0


@pytest.mark.parametrize(("option", "verdict"), [("OFF", "ok"), ("ON", "unsupported-kind")])
def test_cmake_option_leaves_frames_out(tmp_path: Path, option: str, verdict: str) -> None:
    exe = _cmake_project(tmp_path, FRAME_PROGRAM % verdict, f"-DFERHAL_NO_FRAMES={option}")
    assert subprocess.run([str(exe)], timeout=30).returncode == 0


def test_frames_off_build_decodes_expressions_and_statuses_only(tmp_path: Path, c_driver_build) -> None:
    """Every valid vector through a -DFERHAL_NO_FRAMES driver: frames are refused, the rest as before."""
    exe = c_driver_build(tmp_path, "-DFERHAL_NO_FRAMES")
    vectors = load("valid.json") + load("accepted.json")
    lines = [f"D {v['hex']}" for v in vectors]
    answers = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True,
                             timeout=60).stdout.splitlines()
    assert len(answers) == len(vectors)
    for v, answer in zip(vectors, answers, strict=True):
        if v["message"]["kind"] == "frame":
            assert answer == "err unsupported-kind", v["name"]
        else:
            assert answer.startswith("ok kind="), (v["name"], answer)


# ------------------------------------------------------------------ the LED-board image


def _make(build: Path, *options: str) -> tuple[str, dict[str, object]]:
    tool("arm-none-eabi-gcc", "gcc-arm-none-eabi")
    out = run(["make", "-C", str(ROOT / "firmware" / "led_board"), f"BUILD={build}", *options]).stdout
    return out, json.loads((build / "size_report.json").read_text())


@pytest.mark.parametrize(("cpu", "arch"), [("cortex-m3", "v7"), ("cortex-m0plus", "v6S-M")])
def test_firmware_builds_for_each_cpu_with_a_size_report(tmp_path: Path, cpu: str, arch: str) -> None:
    out, report = _make(tmp_path / cpu, f"CPU={cpu}")
    assert "size report: led_board.elf" in out and "worst-case stack" in out
    attrs = run([tool("arm-none-eabi-readelf", "binutils-arm-none-eabi"), "-A", str(tmp_path / cpu / "ferhal_proto.o")])
    assert f"Tag_CPU_arch: {arch}" in attrs.stdout
    per_object = report["per_object"]
    assert isinstance(per_object, dict)
    assert report["flash"] >= sum(o["flash"] for o in per_object.values())  # type: ignore[operator]
    assert 0 < report["codec_flash"] < report["flash"]  # type: ignore[operator]
    assert 0 < report["stack_worst"] <= report["stack_reserved"]  # type: ignore[operator]
    assert report["dynamic_frames"] == []  # every frame is static: the worst case is a bound


def test_frames_off_image_is_smaller(tmp_path: Path) -> None:
    _, full = _make(tmp_path / "full")
    _, lean = _make(tmp_path / "lean", "FRAMES=0")
    assert lean["codec_flash"] < full["codec_flash"]  # type: ignore[operator]
