"""``ferhal run --dry-run``: everything is checked before anything starts, and the plan can be pasted.

Each case runs the real command in a subprocess; configuration errors are one line on stderr and
exit 2 (DECISIONS, "Processes, exits, waiting"), and nothing is started.
"""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

HEAD = 'broker = "mqtt://127.0.0.1:1883"\n[nodes.a]\n'
DRIVER = HEAD + '[[nodes.a.driver]]\ndriver = "icub"\noptions = { port = "/dev/ttyACM0" }\n'
CAMERA = HEAD + '[[nodes.a.camera]]\nname = "webcam"\nsource = "0"\n'


def run(tmp_path: Path, text: str, *extra: str, name: str = "t.toml") -> subprocess.CompletedProcess[str]:
    f = tmp_path / name
    f.write_text(text, encoding="utf-8")
    return subprocess.run(
        [sys.executable, "-m", "ferhal.cli", "run", str(f), "--node", "a", "--dry-run", *extra],
        capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )


def one_line_error(r: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        # driver names against the installed entry points (icub and pepper, pyproject.toml)
        (DRIVER.replace('"icub"', '"icubb"'), ["'icubb'", "icub, icub-yarp, pepper"]),
        # broker URLs: mqtt:// or mqtts:// only
        (DRIVER.replace("mqtt://127.0.0.1:1883", "http://x"), ["http://x", "mqtt"]),
        (DRIVER.replace("mqtt://127.0.0.1:1883", "mqtt://h:70000"), ["70000"]),
        # a forward to another broker is a URL too
        (HEAD + '[[nodes.a.forward]]\nfrom = "a/b"\nto = "c/d"\nbroker = "tcp://x:1"\n', ["tcp://x:1"]),
        # options against the plugin's declared options
        (DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", speed = 3'), ["speed", "baud"]),
        (DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", baud = "fast"'), ["baud", "integer"]),
        (DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", baud = 0'), ["baud = 0", ">= 50"]),
        (DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", eyelids = 1'), ["eyelids", "true or false"]),
        (DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", refresh = -1.0'), ["refresh", "> 0"]),
        (DRIVER.replace('options = { port = "/dev/ttyACM0" }', "options = {}"), ["missing 'port'"]),
        (HEAD + '[[nodes.a.driver]]\ndriver = "pepper"\noptions = { url = "tcp://p:9559", intensity = 2.0 }\n',
         ["intensity = 2.0", "<= 1"]),
        (HEAD + '[[nodes.a.driver]]\ndriver = "pepper"\noptions = { url = "tcp://p:9559", groups = ["-x"] }\n',
         ["groups"]),
        # option keys that the runner sets itself are refused, not appended after the runner's own flags
        (DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", broker = "mqtt://203.0.113.5:1883"'),
         ["options.broker", "set by ferhal run"]),
        (DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", node = "evil"'), ["options.node"]),
        (DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", topic = "x/y"'), ["options.topic"]),
        (DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", allow_port_scheme = "spy"'),
         ["options.allow_port_scheme"]),
        # serial URL schemes outside the allow-list
        (DRIVER.replace("/dev/ttyACM0", "spy://loop://?file=/tmp/x"), ["spy://", "--allow-port-scheme spy"]),
        (DRIVER.replace("/dev/ttyACM0", "hwgrep://.*"), ["hwgrep://"]),
        # numeric ranges of the components
        (CAMERA + "fps = -5\n", ["fps = -5.0", "> 0"]),
        (CAMERA + "fps = nan\n", ["fps = nan"]),
        (CAMERA + "fps = inf\n", ["fps = inf"]),
        (CAMERA + "quality = 0\n", ["quality = 0", "1"]),
        (HEAD + "[[nodes.a.fer]]\nthreads = 0\n", ["threads = 0"]),
        (HEAD + "[[nodes.a.manager]]\nwindow = 0\n", ["window = 0"]),
        (HEAD + "[[nodes.a.broker]]\nport = 65536\n", ["port = 65536", "65535"]),
        (HEAD + '[[nodes.a.forward]]\nfrom = "a/b"\nto = "c/d"\nmax_rate = -1.0\n', ["max_rate = -1.0"]),
        # names that would only fail once the tool runs (and then be restarted forever)
        (CAMERA.replace('name = "webcam"', 'name = "Web Cam"'), ["name = 'Web Cam'", "[a-z0-9_.-]"]),
        (HEAD + '[[nodes.a.manager]]\nfallback = "grumpy"\n', ["fallback = 'grumpy'", "neutral, happy"]),
    ],
)
def test_dry_run_refuses_bad_topologies(tmp_path: Path, text: str, needles: list[str]) -> None:
    one_line_error(run(tmp_path, text), *needles)


def test_broker_override_is_checked(tmp_path: Path) -> None:
    one_line_error(run(tmp_path, DRIVER, "--broker", "http://x"), "http://x")


def test_port_scheme_allowed_by_name(tmp_path: Path) -> None:
    text = DRIVER.replace("/dev/ttyACM0", "spy://loop://")
    one_line_error(run(tmp_path, text), "spy://")
    r = run(tmp_path, text, "--allow-port-scheme", "spy")
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if "ferhal-drive" in x)
    argv = shlex.split(line.split(": ", 1)[1])
    assert "--port=spy://loop://" in argv and "--allow-port-scheme=spy" in argv


@pytest.mark.parametrize("port", ["/dev/ttyUSB0", "socket://127.0.0.1:5000", "rfc2217://127.0.0.1:5000", "loop://"])
def test_allowed_ports(tmp_path: Path, port: str) -> None:
    r = run(tmp_path, DRIVER.replace("/dev/ttyACM0", port))
    assert r.returncode == 0, r.stderr
    assert f"--port={port}" in r.stdout


def test_plan_is_pasteable(tmp_path: Path) -> None:
    text = DRIVER + '[[nodes.a.camera]]\nname = "webcam"\nsource = "-rf"\n[[nodes.a.broker]]\nport = 1883\n'
    r = run(tmp_path, text)
    assert r.returncode == 0, r.stderr
    cmds = {}
    for line in r.stdout.splitlines():
        if ": " in line and line.startswith("  "):
            label, cmd = line.strip().split(": ", 1)
            cmds[label] = shlex.split(cmd)
    drive, cam, broker = cmds["a/driver#1"], cmds["a/camera#1"], cmds["a/broker#1"]
    # console-script names a user can type, not module:function entry points
    assert drive[0] == "ferhal-drive" and cam[0] == "ferhal-cam" and broker[0] == "ferhal-broker"
    assert not any(":main" in w for c in cmds.values() for w in c)
    # `--` before positional arguments: a camera source "-rf" is a source, not a flag
    assert drive[-2:] == ["--", "icub"] and cam[-2:] == ["--", "-rf"]
    assert "--port=/dev/ttyACM0" in drive and "--broker=mqtt://127.0.0.1:1883" in drive


def test_plan_escapes_control_characters(tmp_path: Path) -> None:
    # a reviewer's terminal must show what runs: no raw ESC, CR, C1 CSI or bidi override in the plan
    text = DRIVER.replace("/dev/ttyACM0", "/dev/tty\\u001b[2K\\rUSB0\\u009b\\u202e")
    r = run(tmp_path, text)
    assert r.returncode == 0, r.stderr
    for ch in ("\x1b", "\r", "\x9b", "\u202e"):
        assert ch not in r.stdout
    line = next(x for x in r.stdout.splitlines() if "ferhal-drive" in x)
    assert "\\x1b" in line and "\\r" in line and "\\u009b" in line and "\\u202e" in line
    # the escaped form is bash's $'...': pasting it gives the original argument back
    cmd = line.split(": ", 1)[1]
    out = subprocess.run(["bash", "-c", f"printf '%s\\0' {cmd}"], capture_output=True, timeout=10).stdout
    assert "--port=/dev/tty\x1b[2K\rUSB0\x9b\u202e".encode() in out.split(b"\0")


def test_error_lines_escape_control_characters(tmp_path: Path) -> None:
    r = run(tmp_path, DRIVER.replace('"icub"', '"ic\\u001b[31mub"'))
    line = one_line_error(r, "\\x1b[31m")
    assert "\x1b" not in line


def test_deeply_nested_topology_is_one_line(tmp_path: Path) -> None:
    deep = DRIVER.replace('port = "/dev/ttyACM0"', 'port = "x", mapping = ' + "[" * 3000 + "]" * 3000)
    one_line_error(run(tmp_path, deep), "nested")
    deep2 = HEAD + "x = " + "{a=" * 5000 + "1" + "}" * 5000 + "\n"
    one_line_error(run(tmp_path, deep2), "nested")


def test_nesting_that_parses_is_still_bounded(tmp_path: Path) -> None:
    # 100 levels: tomllib parses it, the runner refuses it before walking it
    text = DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", mapping = ' + "[" * 100 + "]" * 100)
    one_line_error(run(tmp_path, text), "nested too deeply")


def test_checks_hold_without_dry_run_too(tmp_path: Path) -> None:
    # the supervisor checks the same before it starts anything (no broker runs here: nothing may start)
    for text in (DRIVER.replace('"icub"', '"icubb"'),
                 DRIVER.replace('port = "/dev/ttyACM0"', 'port = "/dev/ttyACM0", broker = "mqtt://203.0.113.5"')):
        f = tmp_path / "t.toml"
        f.write_text(text)
        r = subprocess.run([sys.executable, "-m", "ferhal.cli", "run", str(f), "--node", "a"],
                           capture_output=True, text=True, timeout=60)
        one_line_error(r, "a/driver#1")


@pytest.mark.parametrize("seconds", ["nan", "-1", "0", "inf"])
def test_seconds_must_be_positive_and_finite(tmp_path: Path, seconds: str) -> None:
    one_line_error(run(tmp_path, CAMERA, "--seconds", seconds), "--seconds")


def test_plan_hides_broker_passwords(tmp_path: Path) -> None:
    text = 'broker = "${broker}"\n[vars]\nbroker = "mqtt://127.0.0.1:1883"\n' + DRIVER.split("\n", 1)[1]
    r = run(tmp_path, text, "--set", "broker=mqtt://lab:s3cret@127.0.0.1:1883")
    assert r.returncode == 0, r.stderr
    assert "s3cret" not in r.stdout and "mqtt://lab:***@127.0.0.1:1883" in r.stdout


def test_tools_in_a_topology_run_with_wait() -> None:
    """DECISIONS: topology nodes wait and retry for their device and broker (`--wait`), so a node started
    before its broker or with its robot still booting comes up by itself instead of exiting."""
    from ferhal.topology.model import parse_topology
    from ferhal.topology.runner import child_args

    topo = parse_topology(
        'broker = "mqtt://127.0.0.1:1883"\n'
        '[[nodes.a.camera]]\nname = "cam0"\nsource = "x.png"\n'
        '[[nodes.a.fer]]\n'
        '[[nodes.a.driver]]\ndriver = "icub"\noptions = { port = "/dev/ttyACM0" }\n',
        "t.toml",
    )
    for comp in topo.nodes["a"].components:
        args = child_args(comp, topo.broker, "a", quiet=False)
        assert "--wait" in args[: args.index("--")] if "--" in args else "--wait" in args, (comp.kind, args)
