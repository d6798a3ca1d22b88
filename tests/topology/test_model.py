"""Topology files: variables, when-conditions, validation errors, forward cycles."""

from __future__ import annotations

from pathlib import Path

import pytest

from ferhal import ConfigError
from ferhal.topology import load_topology, parse_topology
from ferhal.topology.model import parse_set_options, topic_matches

BASE = """
broker = "mqtt://127.0.0.1:1883"
[vars]
cam_source = "webcam"
[nodes.pc-webcam]
[[nodes.pc-webcam.camera]]
name = "webcam"
source = "0"
[nodes.pc-a]
[[nodes.pc-a.forward]]
from = "ferhal/frames/${cam_source}"
to = "ferhal/frames/esr9"
resize = [320, 240]
encoding = "jpeg"
[[nodes.pc-a.forward]]
from = "ferhal/frames/icub"
to = ["ferhal/frames/extra"]
when = { cam_source = ["icub", "pepper"] }
[nodes.pc-a.manager]
[nodes.s-1.fer]
model = "default"
"""


def test_variables_and_defaults() -> None:
    t = parse_topology(BASE)
    fwd = t.node("pc-a").of_kind("forward")
    assert len(fwd) == 1 and fwd[0]["from"] == "ferhal/frames/webcam" and fwd[0]["resize"] == (320, 240)
    assert fwd[0]["to"] == ["ferhal/frames/esr9"] and fwd[0]["max_rate"] == 0.0
    cam = t.node("pc-webcam").of_kind("camera")[0]
    assert cam["fps"] == 30.0 and cam["format"] == "jpeg"
    assert t.node("s-1").of_kind("fer")[0]["output"] == "ferhal/expressions/esr9"
    assert t.node("pc-a").of_kind("manager")[0]["outputs"] == ["ferhal/expressions/icub", "ferhal/expressions/pepper"]


def test_set_chooses_routes() -> None:
    t = parse_topology(BASE, overrides={"cam_source": "pepper"})
    fwd = t.node("pc-a").of_kind("forward")
    assert [f["from"] for f in fwd] == ["ferhal/frames/pepper", "ferhal/frames/icub"]
    assert t.variables == {"cam_source": "pepper"}


@pytest.mark.parametrize(
    ("text", "overrides", "match"),
    [
        (BASE, {"cam": "x"}, r"declares no variable 'cam'"),
        (BASE.replace("${cam_source}", "${camera}"), None, r"unknown variable \$\{camera\}"),
        (BASE.replace('name = "webcam"\n', ""), None, r"camera #1: missing required field 'name'"),
        (BASE.replace("resize = [320, 240]", "resize = [320]"), None, r"resize = \[320\]: must be \[width, height\]"),
        (BASE.replace('encoding = "jpeg"', 'encoding = "gif"'), None, r"encoding = 'gif': must be one of"),
        (BASE.replace('model = "default"', "modle = 1"), None, r"unknown field\(s\) \['modle'\]"),
        (BASE.replace("[nodes.s-1.fer]", "[nodes.s-1.ferr]"), None, r"unknown key 'ferr'"),
        (BASE.replace("[nodes.s-1.fer]", "[nodes.S1.fer]"), None, r"node 'S1': node names"),
        ("broker = 1\n[nodes.a]\n", None, r"broker = 1: must be a URL"),
        ("[vars]\n", None, r"a topology needs at least one node"),
        ("nodes = 3 = 4", None, r"not valid TOML"),
        ("brokr = 'x'\n[nodes.a]\n", None, r"unknown top-level key"),
        (BASE + '\n[[nodes.pc-a.forward]]\nfrom = "a"\nto = "b/+"\n', None, r"has no wildcards"),
        (BASE.replace('when = { cam_source = ["icub", "pepper"] }', "when = { nope = 1 }"), None,
         r"when.nope: no such variable"),
    ],
)
def test_clear_errors(text: str, overrides: dict | None, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_topology(text, "lab.toml", overrides)


def test_unknown_node() -> None:
    with pytest.raises(ConfigError, match=r"unknown node 'pc-b'; the nodes are: pc-webcam, pc-a, s-1"):
        parse_topology(BASE).node("pc-b")


def test_forward_cycles_are_found() -> None:
    cyc = BASE + """
[[nodes.pc-a.forward]]
from = "ferhal/frames/esr9"
to = "ferhal/frames/loop"
[nodes.s-1]
[[nodes.s-1.forward]]
from = "ferhal/frames/+"
to = "ferhal/frames/webcam"
"""
    with pytest.raises(ConfigError, match=r"forwards form a cycle: .*pc-a/forward#1"):
        parse_topology(cyc.replace("[nodes.s-1.fer]\nmodel = \"default\"\n", ""))


def test_forward_to_another_broker_is_not_a_cycle() -> None:
    other = BASE + """
[[nodes.pc-a.forward]]
from = "ferhal/frames/esr9"
to = "ferhal/frames/webcam"
broker = "mqtt://10.0.0.2:1883"
"""
    t = parse_topology(other)
    assert t.node("pc-a").of_kind("forward")[-1]["broker"] == "mqtt://10.0.0.2:1883"


def test_topic_matches() -> None:
    assert topic_matches("a/+/c", "a/b/c") and topic_matches("a/#", "a/b/c") and topic_matches("#", "x")
    assert not topic_matches("a/+", "a/b/c") and not topic_matches("a/b", "a")


def test_set_options_and_files(tmp_path: Path) -> None:
    assert parse_set_options(["a=b", "c = d"]) == {"a": "b", "c": "d"}
    with pytest.raises(ConfigError, match="expected NAME=VALUE"):
        parse_set_options(["oops"])
    with pytest.raises(ConfigError, match="cannot read topology"):
        load_topology(tmp_path / "missing.toml")
    p = tmp_path / "lab.toml"
    p.write_text(BASE)
    assert load_topology(p, {"cam_source": "icub"}).name == "lab"


MANAGER = "[nodes.a.manager]\n"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        # a bad topic used to pass validation and kill the manager's thread at its first publish
        (MANAGER + 'outputs = ["ferhal/expressions/ic+ub"]\n', r"manager #1: outputs = .*ic\+ub.*wildcard"),
        ('[[nodes.a.forward]]\nfrom = "a"\nto = ["b", "c\\u0000"]\n', r"forward#1: to = 'c\\x00': .*NUL"),
        (MANAGER + 'input = "ferhal/#/esr9"\n', r"manager #1: input = .*'#' must be a whole level"),
        ('[nodes.a.fer]\noutput = ""\n', r"fer #1: output = '': .*empty"),
        ('[nodes.a.fer]\ninput = "ferhal/frames/x\\u0000"\n', r"fer #1: input = .*NUL"),
        ('[[nodes.a.forward]]\nfrom = "a/b#"\nto = "c"\n', r"forward #1: from = 'a/b#'"),
        ('[nodes.a.driver]\ndriver = "icub"\ntopic = "x/+y"\n', r"driver #1: topic = 'x/\+y'"),
        ('[nodes.a.camera]\nname = "c"\nsource = "0"\ntopic = "f/#"\n', r"camera #1: topic = 'f/#'"),
    ],
)
def test_topics_are_checked_before_anything_starts(text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_topology(text, "lab.toml")


def test_empty_optional_topics_keep_their_defaults() -> None:
    t = parse_topology('[nodes.a.camera]\nname = "c"\nsource = "0"\n[nodes.a.driver]\ndriver = "icub"\n')
    assert t.node("a").of_kind("camera")[0]["topic"] == "" and t.node("a").of_kind("driver")[0]["topic"] == ""
