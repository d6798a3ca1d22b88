"""The mocks' pictures are written through a private temporary name (issue 18 item 9): a link planted at the
old predictable temporary name, or at the picture itself, is never followed."""

from __future__ import annotations

from pathlib import Path

from ferhal.firmware_mocks.icub_face import IcubFaceMock
from ferhal.firmware_mocks.naoqi_leds import NaoqiLedsMock


def _plant(folder: Path, names: list[str], victim: Path) -> None:
    for name in names:
        (folder / name).symlink_to(victim)


def test_face_board_png_never_follows_links(tmp_path: Path) -> None:
    victim = tmp_path / "victim"
    victim.write_text("keep\n")
    out = tmp_path / "out"
    out.mkdir()
    _plant(out, [".face.png.tmp.png", "face.png"], victim)
    with IcubFaceMock() as board:
        board.write_png(out / "face.png")
    assert victim.read_text() == "keep\n"
    assert not (out / "face.png").is_symlink() and (out / "face.png").read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in out.iterdir()) == [".face.png.tmp.png", "face.png"]  # the planted link stays


def test_naoqi_png_never_follows_links(tmp_path: Path) -> None:
    victim = tmp_path / "victim"
    victim.write_text("keep\n")
    out = tmp_path / "out"
    out.mkdir()
    _plant(out, [".pepper.png.tmp", "pepper.png"], victim)
    with NaoqiLedsMock(port=0) as mock:
        mock.save_png(out / "pepper.png")
    assert victim.read_text() == "keep\n"
    assert not (out / "pepper.png").is_symlink() and (out / "pepper.png").read_bytes()[:4] == b"\x89PNG"
