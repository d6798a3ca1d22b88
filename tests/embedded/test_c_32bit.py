"""Size arithmetic near SIZE_MAX in the C codec (issue 18 item 13), on a 64-bit and a 32-bit size_t.

FERHAL_FRAME_BOUND used to wrap around for message lengths near SIZE_MAX (a small bound, then
framing read and wrote far past the buffers); the encoder's size likewise. Every driver test of
test_c_codec.py also runs on the -m32 build (the ``driver`` fixture's "m32" parameter).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest


@pytest.mark.parametrize("arch", [[], ["-m32"]], ids=["native", "m32"])
def test_frame_bound_and_encoder_saturate_instead_of_wrapping(tmp_path: Path, c_compile, arch: list[str]) -> None:  # type: ignore[no-untyped-def]
    exe = c_compile(tmp_path / "bounds", ["ferhal_proto.c", "tests/bounds.c"], ["-O2", *arch])
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=30)
    lines = proc.stdout.splitlines()
    assert lines[0] == ("size_t 32 bits" if arch else "size_t 64 bits")
    assert [line for line in lines if line.startswith("FAIL")] == []
    assert lines[-1] == "done 0" and proc.returncode == 0, proc.stdout + proc.stderr
    assert sum(line.startswith("ok ") for line in lines) == 13


def test_the_32_bit_driver_really_is_32_bit(c_build) -> None:  # type: ignore[no-untyped-def]
    head = Path(c_build["m32"]).read_bytes()[:5]
    assert head[:4] == b"\x7fELF" and head[4] == 1  # ELFCLASS32
