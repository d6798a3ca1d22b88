"""The ``icub`` entry point: registration, ferhal-drive's options, and the mock's independence."""

from __future__ import annotations

import argparse
import ast
import inspect
from pathlib import Path

import pytest

from ferhal.drivers import DriverPlugin, available_drivers, load_plugin
from ferhal.drivers.icub_face_serial import IcubFaceDriver, IcubFacePlugin
from ferhal.firmware_mocks import icub_face, icub_face_draw
from ferhal.firmware_mocks.icub_face import IcubFaceMock


def test_entry_point_is_registered() -> None:
    assert "icub" in available_drivers()
    plugin = load_plugin("icub")
    assert plugin is IcubFacePlugin and issubclass(plugin, DriverPlugin)
    assert plugin.name == "icub" and plugin.default_topic == "ferhal/expressions/icub"


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="ferhal-drive icub")
    IcubFacePlugin.add_arguments(parser)
    return parser.parse_args(argv)


def test_cli_options_defaults_and_port_required(capsys: pytest.CaptureFixture[str]) -> None:
    args = _parse(["--port", "/dev/ttyACM0"])
    assert (args.port, args.emotions, args.mapping, args.baud, args.eyelids, args.refresh) == (
        "/dev/ttyACM0", None, None, 9600, True, None)
    with pytest.raises(SystemExit):
        _parse([])
    assert "--port" in capsys.readouterr().err


def test_open_from_args_drives_the_board(mock: IcubFaceMock, old_ini: Path, tmp_path: Path) -> None:
    mapping = tmp_path / "m.toml"
    mapping.write_text('[fear]\nraw = ["L08", "R08", "M04"]\n')
    args = _parse(["--port", mock.path, "--emotions", str(old_ini), "--mapping", str(mapping),
                   "--no-eyelids", "--refresh", "30", "--baud", "9600"])
    drv = IcubFacePlugin.open_from_args(args)
    try:
        assert isinstance(drv, IcubFaceDriver)
        assert drv.refresh == 30 and drv.planner.eyelids is False
        drv.show("happy")  # old file: hap S=50h, but eyelids are off
        drv.show("fear")
        want = ["L02", "R02", "M0B", "L08", "R08", "M04"]
        assert mock.wait_for(lambda m: len(m.commands) >= len(want))
        assert mock.commands == want
    finally:
        drv.close()


def test_mock_imports_no_driver_code() -> None:
    for module in (icub_face, icub_face_draw):
        tree = ast.parse(inspect.getsource(module))
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            for name in names:
                assert "drivers" not in name and "icub_face_serial" not in name, (module.__name__, name)
