"""ferhal-fer's --detector / --track / --no-align, and the topology `fer` component's `detector` and `track`
keys that reach them."""

from __future__ import annotations

import pytest

from ferhal import ConfigError
from ferhal.topology.model import parse_topology
from ferhal.topology.runner import child_args

TEXT = """
broker = "mqtt://127.0.0.1:1883"
[[nodes.s-1.fer]]
{keys}
"""


def _fer_args(keys: str) -> list[str]:
    topo = parse_topology(TEXT.format(keys=keys), "t.toml")
    comp = topo.nodes["s-1"].components[0]
    return child_args(comp, topo.broker, "s-1", quiet=False)


def _opt(args: list[str], name: str) -> str:
    """The value of ``--name=value`` in a child's command line (the runner joins each value to its flag)."""
    values = [a.split("=", 1)[1] for a in args if a.startswith(name + "=")]
    assert len(values) == 1, args
    return values[0]


def test_defaults_are_yunet_and_largest():
    args = _fer_args("")
    assert _opt(args, "--detector") == "yunet" and _opt(args, "--track") == "largest"


def test_keys_are_passed_on():
    args = _fer_args('detector = "haar"\ntrack = "center"')
    assert _opt(args, "--detector") == "haar" and _opt(args, "--track") == "center"


def test_unknown_detector_is_a_config_error():
    with pytest.raises(ConfigError, match="detector = 'cnn': must be one of 'yunet', 'haar', 'none'"):
        _fer_args('detector = "cnn"')


def test_ferhal_fer_detector_option():
    import subprocess
    import sys

    bad = subprocess.run([sys.executable, "-m", "ferhal.fer.node", "--detector", "cnn"], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 2 and "argument --detector: invalid choice: 'cnn'" in bad.stderr
    from ferhal.fer.node import build_parser

    a = build_parser().parse_args([])
    assert (a.detector, a.track, a.align) == ("yunet", "largest", True)
    a = build_parser().parse_args(["--detector", "none", "--track", "center", "--no-align"])
    assert (a.detector, a.track, a.align) == ("none", "center", False)
