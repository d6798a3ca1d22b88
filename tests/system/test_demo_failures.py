"""``ferhal demo`` fails loudly and at once, keeps every node's log, never mixes runs, owns its broker's port,
and writes its output folder safely (issue 11 §3/§4, issue 18 items 9 and 12)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

FERHAL = str(Path(sys.executable).with_name("ferhal"))


def _demo(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([FERHAL, "demo", *args], capture_output=True, text=True, timeout=timeout)


def test_no_webcam_is_named_at_once(tmp_path: Path) -> None:
    t0 = time.monotonic()
    r = _demo("--source", "7", "--out", str(tmp_path / "out"))  # no /dev/video7 on a test machine
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert err[-1].startswith("ferhal demo: camera:") and "cannot open" in err[-1], r.stderr
    assert "Traceback" not in r.stderr
    assert time.monotonic() - t0 < 30  # not the full 20 s run plus start-up


def test_a_file_that_is_no_image_is_named_at_once(tmp_path: Path) -> None:
    bad = tmp_path / "notimg.png"
    bad.write_text("this is not a picture\n")
    r = _demo("--source", str(bad), "--out", str(tmp_path / "out"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert "camera:" in r.stderr and "gives no frame" in r.stderr and "notimg.png" in r.stderr, r.stderr
    r = _demo("--source", str(tmp_path / "missing.png"), "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and "camera:" in r.stderr and "no such image file" in r.stderr, r.stderr


def test_port_held_by_another_program_is_refused(tmp_path: Path) -> None:
    with socket.socket() as other:  # a foreign listener: the demo must not take it for its broker
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        r = _demo("--port", str(port), "--out", str(tmp_path / "out"))
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"--port {port}" in r.stderr and "already in use" in r.stderr, r.stderr
    r = _demo("--port", "70000", "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and "0..65535" in r.stderr


def test_output_folder_must_be_private_and_yours(tmp_path: Path) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    r = _demo("--out", str(shared))
    assert r.returncode == 2 and "writable by other users" in r.stderr and "chmod go-w" in r.stderr, r.stderr
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    (tmp_path / "elsewhere").mkdir()
    r = _demo("--out", str(link))
    assert r.returncode == 2 and "symbolic link" in r.stderr, r.stderr
    if os.getuid() == 0:  # only root can hand a folder to another user
        theirs = tmp_path / "theirs"
        theirs.mkdir()
        os.chown(theirs, 65534, 65534)
        r = _demo("--out", str(theirs))
        assert r.returncode == 2 and "not to you" in r.stderr, r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_full_run_on_a_fixed_port_keeps_logs_and_never_mixes_or_follows_links(tmp_path: Path) -> None:
    import ferhal
    from ferhal.protocol import StatusMessage

    out = tmp_path / "out"
    out.mkdir()
    # an earlier run's leftovers, and links planted where the demo writes
    (out / "icub-anger.png").write_bytes(b"old picture")
    (out / "logs").mkdir()
    (out / "logs" / "old-node.log").write_text("old\n")
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me\n")
    (out / "summary.json").symlink_to(victim)
    (out / "pepper.png").symlink_to(victim)
    (out / "logs" / "pc-a.log").symlink_to(victim)
    keep = out / "notes.txt"  # not the demo's: left alone
    keep.write_text("mine\n")

    statuses: list[str] = []
    # the port is picked free, released, then bound by the demo's broker: if another program took it in
    # between, the demo exits 2 naming it "already in use" (tested above); then try another, at most 3 times
    for _attempt in range(3):
        port = _free_port()
        proc = subprocess.Popen([FERHAL, "demo", "--seconds", "12", "--port", str(port), "--out", str(out),
                                 "--no-table"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        bus = None
        deadline = time.monotonic() + 90
        while bus is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                bus = ferhal.connect(f"mqtt://127.0.0.1:{port}", timeout=2)
            except Exception:
                time.sleep(0.5)
        if bus is not None or proc.poll() is None:
            break
        stdout, stderr = proc.communicate(timeout=60)
        if not (proc.returncode == 2 and "already in use" in stderr):
            break
    try:
        assert bus is not None, "the demo's broker never listened on --port"
        got = threading.Event()

        def on_status(topic: str, msg: object) -> None:
            if isinstance(msg, StatusMessage):
                statuses.append(topic)
                got.set()

        with bus:
            bus.subscribe("ferhal/status/#", on_status)
            assert got.wait(30), "no node status on the demo's broker"
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stdout[-2000:] + stderr[-2000:]
    assert f"mqtt://127.0.0.1:{port}" in stdout
    assert victim.read_text() == "keep me\n"
    assert not (out / "summary.json").is_symlink() and not (out / "pepper.png").is_symlink()
    assert keep.read_text() == "mine\n"
    summary = json.loads((out / "summary.json").read_text())
    present = sorted(str(p) for p in out.glob("*.png"))
    assert summary["pictures"] == present
    assert str(out / "icub-anger.png") not in present  # the earlier run's picture is gone
    assert summary["failed"] is None
    # both bundled photographs reached the model (each held --hold 3 s): the smile and Grace Hopper's neutral
    assert {"happy", "neutral"} <= set(summary["model_raw"]), summary["model_raw"]
    logs = sorted(p.name for p in (out / "logs").iterdir())
    assert logs == ["broker.log", "pc-a.log", "pc-icub.log", "pc-pepper.log", "pc-webcam.log", "s-1.log"], logs
    assert not (out / "logs" / "pc-a.log").is_symlink()
    assert (out / "logs" / "pc-webcam.log").stat().st_size > 0
    assert [p for p in out.iterdir() if p.name.startswith(".")] == []  # no temporary files left
