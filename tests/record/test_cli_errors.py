"""``ferhal record | replay | report``'s usage and run-time errors, in this process: exit 2 for what the user
gave wrong, exit 1 for what failed while running, each one line saying what to do."""

from __future__ import annotations

import signal
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from ferhal.record import cli
from ferhal.record.writer import SessionWriter


@pytest.fixture(autouse=True)
def _keep_signal_handlers() -> Iterator[None]:
    """record/replay install SIGINT/SIGTERM handlers: give pytest its own back afterwards."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGXFSZ)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def _err(capsys: pytest.CaptureFixture[str]) -> str:
    return capsys.readouterr().err.strip()


def _session(path: Path, n: int = 30) -> Path:
    w = SessionWriter(path, compression="none", chunk_size=256)
    for i in range(n):
        w.add_received(f"ferhal/test/{i % 3}", bytes([i]) * 40, False, 1_000_000_000 + i * 10_000_000)
    w.close()
    return path


@pytest.mark.parametrize(("text", "size"), [("1GB", 1 << 30), ("512M", 512 << 20), ("4096", 4096),
                                            ("1.5k", 1536), (" 2kb ", 2048)])
def test_sizes_are_binary_units(text: str, size: int) -> None:
    assert cli.parse_size(text) == size


@pytest.mark.parametrize("text", ["lots", "0", "1BK", "GB"])
def test_a_bad_size_is_a_usage_error(text: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["record", "-o", str(tmp_path / "x.mcap"), "--split-size", text])
    assert exc.value.code == 2
    assert _err(capsys) == (f"ferhal record: argument --split-size: {text!r} is not a size (e.g. 1GB, 512MB) "
                            "(see ferhal record --help)")


@pytest.mark.parametrize(("argv", "line"), [
    (["--duration", "0"], "ferhal record: --duration 0.0: must be positive"),
    (["--flush-interval", "-1"], "ferhal record: --flush-interval -1.0: must be positive"),
    (["ferhal/#/x"], "ferhal record: "),
    (["--broker", "ftp://127.0.0.1"], "ferhal record: "),
])
def test_bad_record_options_exit_2_and_write_nothing(argv: list[str], line: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "x.mcap"
    assert cli.main(["record", "-o", str(out), *argv]) == 2
    err = _err(capsys)
    assert err.startswith(line) and "\n" not in err and len(err) > len("ferhal record: ") + 5, err
    assert not out.exists()


def test_a_system_topic_is_not_checked_as_a_ferhal_pattern_but_the_output_folder_is(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "missing" / "x.mcap"
    assert cli.main(["record", "$SYS/#", "-o", str(out)]) == 2
    assert _err(capsys) == f"ferhal record: cannot create {out}: No such file or directory"


def test_recover_of_a_file_that_is_no_recording_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 64)
    assert cli.main(["record", "--recover", str(bad), "-o", str(tmp_path / "r.mcap")]) == 1
    err = _err(capsys)
    assert err.startswith("ferhal record: ") and "wrong magic" in err and "\n" not in err
    assert not (tmp_path / "r.mcap").exists()


def test_recover_of_a_complete_file_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = _session(tmp_path / "s.mcap")
    assert cli.main(["record", "--recover", str(f)]) == 0
    assert _err(capsys) == (f"ferhal record: recovered 30 messages from {f} into "
                            f"{tmp_path / 's.recovered.mcap'} (it was complete)")


def test_replay_to_an_unreachable_broker_exits_1(tmp_path: Path, free_port, capsys: pytest.CaptureFixture[str]) -> None:
    f = _session(tmp_path / "s.mcap")
    port = free_port()
    assert cli.main(["replay", str(f), "--broker", f"mqtt://127.0.0.1:{port}"]) == 1
    err = _err(capsys)
    assert err.startswith("ferhal replay: ") and f"127.0.0.1:{port}" in err and "\n" not in err, err


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_replay_options_and_damage_found_while_replaying(broker, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    f = _session(tmp_path / "s.mcap")
    assert cli.main(["replay", str(f), "--broker", broker.url, "--rate", "0"]) == 2
    assert _err(capsys) == "ferhal replay: --rate 0.0: must be positive"
    assert cli.main(["replay", str(f), "--broker", broker.url, "--start", "2", "--end", "1"]) == 2
    assert _err(capsys) == "ferhal replay: --end 1.0 must be after --start 2.0"
    # a positive control: the whole file replays
    assert cli.main(["replay", str(f), "--broker", broker.url, "--rate", "100", "-q"]) == 0
    assert _err(capsys) == f"ferhal replay: sent 30 messages from {f}"
    cut = tmp_path / "cut.mcap"
    data = f.read_bytes()
    cut.write_bytes(data[: len(data) // 2])  # opens (the header is whole), fails part-way through
    assert cli.main(["replay", str(cut), "--broker", broker.url, "--rate", "100", "-q"]) == 1
    err = _err(capsys)
    assert err.startswith("ferhal replay: ") and str(cut) in err and "\n" not in err, err


def test_report_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not a recording at all")
    assert cli.main(["report", str(bad), "-o", str(tmp_path / "rep")]) == 1
    err = _err(capsys)
    assert err.startswith("ferhal report: ") and "\n" not in err
    f = _session(tmp_path / "s.mcap")
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder\n")
    assert cli.main(["report", str(f), "-o", str(blocker / "rep")]) == 2
    assert _err(capsys) == f"ferhal report: cannot write to {blocker / 'rep'}: Not a directory"


def test_without_the_record_extra_the_commands_say_what_to_install(monkeypatch: pytest.MonkeyPatch,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "zstandard", None)  # as if not installed
    assert cli.main(["info", "x.mcap"]) == 2
    assert _err(capsys) == "ferhal info: needs the record extra (zstandard is missing): pip install 'ferhal[record]'"
