"""The recorder and the replayer as processes on real brokers: byte-identical round trip, SIGKILL, full disk."""

from __future__ import annotations

import random
import re
import resource
import signal
import subprocess
import time
from pathlib import Path

import pytest
from mcap.records import Message
from mcap.stream_reader import StreamReader

import ferhal
from ferhal.protocol import Encoding, ExpressionMessage, FrameMessage, State, StatusMessage, encode
from ferhal.record.format import SessionError
from ferhal.record.reader import Reader, read_session


def _stream(n: int) -> list[tuple[str, bytes]]:
    rnd = random.Random(7)
    out = []
    for i in range(n):
        out.append(("ferhal/frames/cam", encode(FrameMessage(source="cam", seq=i, width=64, height=48,
                                                             encoding=Encoding.JPEG, data=rnd.randbytes(2000)))))
        out.append(("ferhal/expressions/esr9", encode(ExpressionMessage(source="esr9", seq=i, category=i % 8,
                                                                        frame=i))))
        if i % 10 == 0:
            out.append(("lab/notes", f"note {i}".encode()))  # not protocol v1: kept raw
    return out


def _publish(url: str, items: list[tuple[str, bytes]], pause: float = 0.002) -> None:
    with ferhal.connect(url) as bus:
        for topic, data in items:
            bus.publish(topic, data)
            time.sleep(pause)
        assert bus.flush(10)


def _validated(path: Path) -> list[Message]:
    """Every record through the mcap library's own stream reader, CRCs checked."""
    with open(path, "rb") as fh:
        return [r for r in StreamReader(fh, validate_crcs=True).records if isinstance(r, Message)]


def test_round_trip_byte_identical_in_order(broker, recorder, collector, run_ferhal, tmp_path: Path,
                                            wait_for) -> None:
    status = encode(StatusMessage(source="cam", state=State.ONLINE))
    with ferhal.connect(broker.url) as bus:
        bus.publish("ferhal/status/cam", status, retain=True)
        assert bus.flush(10)
    out = tmp_path / "s.mcap"
    rec = recorder(out, broker.url, "ferhal/#", "lab/#", "--flush-interval", "0.2", "--status-every", "0.2")
    items = _stream(60)
    _publish(broker.url, items)

    def all_recorded() -> bool:  # polled, not slept for: a slow machine may need longer than a fixed pause
        counts = re.findall(r"(\d+) msgs", rec.stderr())
        return bool(counts) and int(counts[-1]) >= len(items) + 1

    wait_for(all_recorded, 10, "the recorder's status line to count every message")
    assert rec.stop() == 0, rec.stderr()
    assert "0 dropped" in rec.stderr() or "DROPPED" not in rec.stderr()
    assert f"wrote {out}: {len(items) + 1} messages" in rec.stderr()
    assert "6 not protocol v1 (kept raw)" in rec.stderr()

    assert len(_validated(out)) == len(items) + 1
    session, entries = read_session(out)
    assert session.complete
    assert (entries[0].topic, entries[0].data, entries[0].retained) == ("ferhal/status/cam", status, True)
    assert [(e.topic, e.data) for e in entries[1:]] == items
    assert all(not e.retained for e in entries[1:])

    # the same bytes, in the same order, come out of a replay; the retained status first and retained
    sub = collector(broker.url, "#")
    wait_for(lambda: any(t == "ferhal/status/cam" for t, *_ in sub.items()), 10, "the broker's retained status")
    sub.got.clear()
    r = run_ferhal("replay", str(out), "--broker", broker.url, "--rate", "4", timeout=120)
    assert r.returncode == 0, r.stderr
    assert f"sent {len(items) + 1} messages" in r.stderr and "100 %" in r.stderr
    wait_for(lambda: len(sub.items()) >= len(items) + 1, 10, "every replayed message")
    got = sub.items()
    assert (got[0][0], got[0][1]) == ("ferhal/status/cam", status)
    assert [(t, d) for t, d, _r, _at in got[1:]] == items


def _sink_stamps(path: Path) -> list[int]:
    return [e.log_time for e in Reader(path, lenient=True).entries()]


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_sigkilled_recording_recovers(broker, recorder, run_ferhal, tmp_path: Path) -> None:
    out = tmp_path / "k.mcap"
    rec = recorder(out, broker.url, "--flush-interval", "0.3")
    items = _stream(400)
    published_at: list[float] = []
    with ferhal.connect(broker.url) as bus:
        for topic, data in items:  # ~20 messages per second for a few seconds, then the kill mid-stream
            bus.publish(topic, data)
            published_at.append(time.monotonic())
            time.sleep(0.05)
            if published_at[-1] - published_at[0] > 4.0:
                break
        bus.flush(10)
        rec.proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        rec.proc.wait(timeout=10)
    with pytest.raises(SessionError, match="truncated|declares"):
        list(Reader(out).entries())
    r = run_ferhal("record", "--recover", str(out))
    assert r.returncode == 0, r.stderr
    fixed = tmp_path / "k.recovered.mcap"
    assert f"into {fixed}" in r.stderr
    kept = _validated(fixed)
    session, entries = read_session(fixed)
    assert session.complete and len(entries) == len(kept)
    sent = [(t, d) for (t, d), _ in zip(items, published_at, strict=False) if t.startswith("ferhal/")]
    assert [(e.topic, e.data) for e in entries] == sent[: len(entries)]  # a prefix, in order
    # everything published more than 2 s before the kill is there (the flush interval is 0.3 s)
    old = sum(1 for (t, _), at in zip(items, published_at, strict=False)
              if at < killed - 2.0 and t.startswith("ferhal/"))
    assert len(entries) >= old > 20


def _limit_file_size(limit: int):
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_file_size_limit_is_a_clear_error(broker, recorder, run_ferhal, tmp_path: Path) -> None:
    out = tmp_path / "f.mcap"
    rec = recorder(out, broker.url, "--flush-interval", "0.2", preexec_fn=_limit_file_size(200_000))
    _publish(broker.url, _stream(200), pause=0.01)
    rc = rec.proc.wait(timeout=30)
    err = rec.stderr()
    assert rc == 1, err
    assert "cannot write" in err and "File too large" in err and "--recover" in err and "Traceback" not in err
    r = run_ferhal("record", "--recover", str(out))
    assert r.returncode == 0, r.stderr
    session, entries = read_session(tmp_path / "f.recovered.mcap")
    assert session.complete and len(entries) > 10


@pytest.fixture
def tiny_tmpfs(tmp_path: Path):
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_full_disk_is_a_clear_error(broker, recorder, run_ferhal, tiny_tmpfs: Path, tmp_path: Path) -> None:
    out = tiny_tmpfs / "d.mcap"
    rec = recorder(out, broker.url, "--flush-interval", "0.2")
    _publish(broker.url, _stream(300), pause=0.01)
    rc = rec.proc.wait(timeout=30)
    err = rec.stderr()
    assert rc == 1, err
    assert "No space left on device" in err and "free some space" in err and "Traceback" not in err
    r = run_ferhal("record", "--recover", str(out), "-o", str(tmp_path / "d.mcap"))
    assert r.returncode == 0, r.stderr
    session, entries = read_session(tmp_path / "d.mcap")
    assert session.complete and len(entries) > 10


def test_usage_and_broker_errors(run_ferhal, dead_port, tmp_path: Path) -> None:
    r = run_ferhal("record")
    assert r.returncode == 2 and r.stderr.strip() == "ferhal record: -o FILE is required (the MCAP file to write)"
    r = run_ferhal("record", "-o", str(tmp_path / "x.mcap"), "--split-size", "lots")
    assert r.returncode == 2 and "is not a size" in r.stderr
    r = run_ferhal("record", "-o", str(tmp_path / "x.mcap"), "--broker", f"mqtt://127.0.0.1:{dead_port()}")
    assert r.returncode == 1 and "cannot reach the broker" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.mcap").exists()  # nothing recorded, no file left
    r = run_ferhal("replay", str(tmp_path / "missing.mcap"))
    assert r.returncode == 2 and "cannot open" in r.stderr
    r = run_ferhal("replay", str(tmp_path / "missing.mcap"), "--remap", "x")
    assert r.returncode == 2 and "FROM=TO" in r.stderr


@pytest.mark.parametrize("broker", ["ferhal"], indirect=True)
def test_recorder_rides_out_a_broker_restart(broker, recorder, tmp_path: Path, wait_for) -> None:
    out = tmp_path / "r.mcap"
    rec = recorder(out, broker.url, "--flush-interval", "0.2", "--status-every", "0.5")
    first = encode(ExpressionMessage(source="esr9", seq=1, category=1))
    second = encode(ExpressionMessage(source="esr9", seq=2, category=2))
    _publish(broker.url, [("ferhal/expressions/esr9", first)])
    broker.kill()
    broker.start()  # same port
    wait_for(lambda: "broker connection lost 1x" in rec.stderr(), 15, "the recorder to say it lost the broker")
    time.sleep(3.0)  # paho reconnects (1 s, then backing off) and subscribes again

    def recorded_second() -> bool:
        _publish(broker.url, [("ferhal/expressions/esr9", second)])
        time.sleep(0.5)
        counts = re.findall(r"(\d+) msgs", rec.stderr())
        return bool(counts) and int(counts[-1]) >= 2

    wait_for(recorded_second, 20, "a message after the restart to be recorded")
    assert rec.stop() == 0, rec.stderr()
    datas = [e.data for e in read_session(out)[1]]
    assert datas[0] == first and second in datas[1:]
