"""Nothing lost across a restart: retained messages, persistent sessions (subscriptions, queued QoS 1/2)
and in-flight QoS 2 survive SIGTERM and SIGKILL (mosquitto with `persistence true` is the reference for
SIGTERM: it saves on exit but loses everything since its last autosave on a crash)."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from broker_helpers import (
    DEADLINE,
    MOSQUITTO,
    BrokerProc,
    Paho,
    PortTaken,
    Raw,
    _stop,
    _wait_listening,
    broker_command,
    check_ferhal_log,
    free_port,
    uid,
    wait_for,
)

from ferhal.broker import codec


@dataclass
class Restartable:
    """A broker on a fixed port and store folder that can be killed and started again."""

    name: str
    tmp: Path
    port: int
    config: str = ""
    proc: BrokerProc | None = None
    runs: int = 0
    port_tries: int = 0

    def start(self) -> BrokerProc:
        self.runs += 1
        store = self.tmp / "store"
        logf = self.tmp / f"{self.name}-{self.runs}.log"
        if self.name == "ferhal":
            cmd = broker_command() + ["--port", str(self.port), "-v"]
            if self.config:
                cfg = self.tmp / "broker.toml"
                cfg.write_text(self.config.replace("@STORE@", str(store)))
                cmd += ["--config", str(cfg)]
            else:
                cmd += ["--persistence", str(store)]
        else:
            store.mkdir(exist_ok=True)
            conf = self.tmp / "mosquitto.conf"
            as_root = "user root\n" if os.geteuid() == 0 else ""
            conf.write_text(f"{as_root}listener {self.port} 127.0.0.1\nallow_anonymous true\n"
                            f"persistence true\npersistence_location {store}/\n")
            cmd = [MOSQUITTO, "-c", str(conf)]
        with open(logf, "wb") as fh:
            p = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
        self.proc = BrokerProc(self.name, self.port, p, logf)
        try:
            _wait_listening(self.proc, self.port)
        except PortTaken:
            # a restart must keep its port (the clients under test reconnect to it); a first start whose
            # picked port was taken meanwhile picks another, at most twice
            if self.runs > 1 or self.port_tries >= 2:
                raise
            self.port, self.runs, self.port_tries = free_port(), 0, self.port_tries + 1
            return self.start()
        return self.proc

    def stop(self, sig: signal.Signals) -> None:
        assert self.proc is not None
        self.proc.proc.send_signal(sig)
        self.proc.proc.wait(10)
        if sig == signal.SIGTERM:
            assert self.proc.proc.returncode == 0, self.proc.log_text()[-2000:]
            check_ferhal_log(self.proc)


@pytest.fixture
def restartable(tmp_path: Path) -> Iterator[callable]:
    made: list[Restartable] = []

    def make(name: str = "ferhal", config: str = "") -> Restartable:
        if name == "mosquitto" and not os.path.exists(MOSQUITTO):
            pytest.skip("mosquitto is not installed")
        r = Restartable(name, tmp_path, free_port(), config)
        made.append(r)
        return r

    yield make
    for r in made:
        if r.proc is not None:
            _stop(r.proc)
            check_ferhal_log(r.proc)


@pytest.mark.parametrize(("name", "sig"), [("ferhal", signal.SIGTERM), ("ferhal", signal.SIGKILL),
                                           ("mosquitto", signal.SIGTERM)])
def test_restart_keeps_retained_and_queued_qos1(restartable, name: str, sig: signal.Signals) -> None:
    r = restartable(name)
    r.start()
    t, cid = uid("pq"), uid("persist")
    sub = Paho(r.port, client_id=cid, clean=False)
    sub.connect()
    assert sub.subscribe((t + "/#", 1)) == [1]
    sub.disconnect()
    pub = Paho(r.port, client_id=uid("pub"))
    pub.connect()
    pub.publish(t + "/status", b"retained-q1", qos=1, retain=True)
    pub.publish(t + "/heartbeat", b"retained-q0", qos=0, retain=True)
    sent = [f"m{i}".encode() for i in range(20)]
    for p in sent:
        pub.publish(t + "/x", p, qos=1)  # acknowledged: from here on it must survive
    # QoS 0 has no acknowledgement: a PUBACK after it (same connection, in order) shows it was handled
    pub.publish(t + "/fence", b"fence", qos=1, retain=False)
    pub.disconnect()
    r.stop(sig)
    r.start()
    back = Paho(r.port, client_id=cid, clean=False)
    assert back.connect() == (0, True)
    got = back.expect(len(sent) + 2)  # an offline session queues QoS 1/2 only: not the QoS 0 heartbeat
    by_topic: dict[str, list[bytes]] = {}
    for m in got:
        by_topic.setdefault(m.topic, []).append(m.payload)
    assert by_topic == {t + "/status": [b"retained-q1"], t + "/x": sent, t + "/fence": [b"fence"]}
    back.disconnect()
    fresh = Paho(r.port, client_id=uid("fresh"))
    fresh.connect()
    fresh.subscribe((t + "/status", 1), (t + "/heartbeat", 0))
    retained = {m.topic: (m.payload, m.retain) for m in fresh.expect(2)}
    assert retained == {t + "/status": (b"retained-q1", True), t + "/heartbeat": (b"retained-q0", True)}
    fresh.disconnect()


def test_sigkill_mid_stream_loses_no_acknowledged_message(restartable) -> None:
    r = restartable()
    r.start()
    t, cid = uid("crash"), uid("crashsub")
    sub = Paho(r.port, client_id=cid, clean=False)
    sub.connect()
    sub.subscribe((t, 1))
    sub.disconnect()
    pub = Raw(r.port)
    pub.connect(uid("crashpub"))
    acked: set[int] = set()
    done = threading.Event()

    def read_acks() -> None:
        while not done.is_set():
            try:
                p = pub.read(timeout=DEADLINE)
            except (ConnectionError, OSError):
                return
            if isinstance(p, codec.Puback):
                acked.add(p.packet_id)

    reader = threading.Thread(target=read_acks, daemon=True)
    reader.start()
    n = 900  # under max_queued_messages (1000): nothing may be dropped for being too many
    try:
        for i in range(1, n + 1):
            pub.send(codec.encode(codec.Publish(t, i.to_bytes(4, "big"), qos=1, packet_id=i)))
            if i == n // 3:
                wait_for(lambda: len(acked) >= 50, what="the first acknowledgements")
            if i == n // 2:
                r.proc.proc.kill()  # in the middle of the stream, acknowledgements in flight
                break
    except OSError:
        pass
    r.proc.proc.wait(10)
    done.set()
    reader.join(DEADLINE)
    pub.close()
    snapshot = set(acked)
    assert len(snapshot) >= 50
    r.start()
    back = Paho(r.port, client_id=cid, clean=False)
    assert back.connect() == (0, True)
    got: set[int] = set()
    end = time.monotonic() + DEADLINE
    while not snapshot <= got and time.monotonic() < end:
        got.update(int.from_bytes(m.payload, "big") for m in back.expect(1))
    assert snapshot <= got, f"{len(snapshot - got)} acknowledged message(s) lost, e.g. {sorted(snapshot - got)[:5]}"
    back.disconnect()


def test_qos2_inflight_both_ways_survives_sigkill(restartable) -> None:
    r = restartable()
    r.start()
    t = uid("q2")
    sub_id = uid("q2sub")
    sub = Raw(r.port)
    sub.connect(sub_id, clean=False)
    sub.send_packet(codec.Subscribe(1, [(t, 2)]))
    assert isinstance(sub.read(), codec.Suback)
    pub_id = uid("q2pub")
    pub = Raw(r.port)
    pub.connect(pub_id, clean=False)
    pub.send_packet(codec.Publish(t, b"once", qos=2, packet_id=5))
    assert pub.read() == codec.Pubrec(5)  # stored: the publisher may now forget the payload...
    d = sub.read()
    assert isinstance(d, codec.Publish) and d.payload == b"once" and d.qos == 2
    sub.send_packet(codec.Pubrec(d.packet_id))
    assert sub.read() == codec.Pubrel(d.packet_id)  # ...and the subscriber holds PUBCOMP back
    r.proc.proc.kill()
    r.proc.proc.wait(10)
    pub.close()
    sub.close()
    r.start()
    pub = Raw(r.port)
    assert pub.connect(pub_id, clean=False).session_present
    pub.send_packet(codec.Publish(t, b"once", qos=2, packet_id=5, dup=True))  # re-sent after reconnect
    assert pub.read() == codec.Pubrec(5)
    pub.send_packet(codec.Pubrel(5))
    assert pub.read() == codec.Pubcomp(5)
    sub = Raw(r.port)
    assert sub.connect(sub_id, clean=False).session_present
    assert sub.read() == codec.Pubrel(d.packet_id)  # the broker remembers it is past PUBREC
    sub.send_packet(codec.Pubcomp(d.packet_id))
    pub.send_packet(codec.Publish(t, b"marker", qos=1, packet_id=6))
    assert pub.read() == codec.Puback(6)
    nxt = sub.read()
    assert isinstance(nxt, codec.Publish) and nxt.payload == b"marker"  # "once" was not delivered twice
    pub.close()
    sub.close()


def test_interval_mode_survives_sigkill_after_its_interval(restartable) -> None:
    r = restartable(config='[persistence]\npath = "@STORE@"\nmode = "interval"\ninterval_s = 0.2\n')
    r.start()
    t = uid("iv")
    pub = Paho(r.port)
    pub.connect()
    pub.publish(t, b"kept", qos=0, retain=True)
    pub.disconnect()
    db = r.tmp / "store" / "ferhal-broker.sqlite3"

    def written() -> bool:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as c:
            return c.execute("SELECT count(*) FROM retained WHERE topic=?", (t,)).fetchone()[0] == 1

    wait_for(written, what="the interval commit")
    r.stop(signal.SIGKILL)
    r.start()
    c = Paho(r.port)
    c.connect()
    c.subscribe((t, 0))
    m = c.expect(1)[0]
    assert (m.payload, m.retain) == (b"kept", True)
    c.disconnect()


def test_full_store_is_a_clear_error_and_acknowledges_nothing_it_cannot_keep(restartable) -> None:
    r = restartable(config='[persistence]\npath = "@STORE@"\nmode = "sync"\nmax_bytes = 131072\n')
    r.start()
    t = uid("full")
    pub = Raw(r.port)
    pub.connect(uid("filler"))
    acked: list[int] = []
    closed = False
    for i in range(1, 200):  # 200 x 8 KiB is far over 128 KiB
        pub.send_packet(codec.Publish(f"{t}/{i}", bytes([i % 251]) * 8192, qos=1, retain=True, packet_id=i))
        try:
            p = pub.read()
        except (ConnectionError, OSError):
            closed = True
            break
        assert p == codec.Puback(i)
        acked.append(i)
    assert closed and acked, "the broker neither filled up nor refused"
    wait_for(lambda: "is full" in r.proc.log_text(), what="the full-store error in the log")
    assert r.proc.alive()
    ok = Paho(r.port)
    ok.connect()  # still serving
    ok.subscribe((t + "/#", 0))
    assert len(ok.expect(len(acked))) == len(acked)
    ok.disconnect()
    r.stop(signal.SIGKILL)
    r.start()  # the store opens after a full disk and a crash
    again = Paho(r.port)
    again.connect()
    again.subscribe((t + "/#", 0))
    assert sorted(int(m.topic.rsplit("/", 1)[1]) for m in again.expect(len(acked))) == acked
    again.disconnect()


@pytest.mark.parametrize(
    ("text", "rule"),
    [
        ('[persistence]\nmode = "sometimes"\npath = "s"\n', "persistence.mode"),
        ('[persistence]\nmode = "sync"\n', "needs persistence.path"),
        ('[persistence]\npath = "s"\nmax_bytes = 10\n', "max_bytes"),
        ('[persistence]\npath = "s"\ninterval_s = 0\n', "interval_s"),
    ],
)
def test_bad_persistence_config_is_one_line_exit_2(tmp_path: Path, text: str, rule: str) -> None:
    cfg = tmp_path / "b.toml"
    cfg.write_text(text)
    res = subprocess.run(broker_command() + ["--config", str(cfg), "--port", "0"], capture_output=True,
                         text=True, timeout=30)
    assert res.returncode == 2 and rule in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr


def test_unreadable_store_is_one_line_exit_2(tmp_path: Path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    (store / "ferhal-broker.sqlite3").write_bytes(b"this is not a database" * 100)
    res = subprocess.run(broker_command() + ["--persistence", str(store), "--port", "0"], capture_output=True,
                         text=True, timeout=30)
    assert res.returncode == 2 and "move the file away" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_store_writes_only_what_is_still_owed_at_commit(tmp_path: Path) -> None:
    """A delivery acknowledged before the next commit never reaches the file; one still owed is written
    with its state at commit time, and an acknowledgement after that deletes its row."""
    from ferhal.broker.persist import Store
    from ferhal.broker.sessions import Delivery, Message

    store = Store(tmp_path, "interval", 1 << 20)
    gone = Delivery(Message("a/b", b"acked early", 1), 1)
    kept = Delivery(Message("a/b", b"still owed", 1), 1)
    gone.rid = store.new_msg("c1", gone)
    kept.rid = store.new_msg("c1", kept)
    kept.pid, kept.state = 7, "publish"
    store.set_msg(kept)
    store.del_msg(gone.rid)
    assert store.commit()
    db = sqlite3.connect(tmp_path / "ferhal-broker.sqlite3")
    rows = db.execute("SELECT client_id, topic, payload, qos, pid, state FROM msgs").fetchall()
    assert rows == [("c1", "a/b", b"still owed", 1, 7, "publish")]
    kept.state = "pubrel"
    store.set_msg(kept)
    assert store.urgent  # sync mode commits this at once: PUBLISH must never be re-sent after PUBREL
    assert store.commit()
    assert db.execute("SELECT state FROM msgs").fetchall() == [("pubrel",)]
    store.del_msg(kept.rid)
    assert store.commit()
    assert db.execute("SELECT count(*) FROM msgs").fetchone() == (0,)
    db.close()
    store.close()


def test_a_store_in_use_by_another_broker_is_one_line_exit_2(restartable, tmp_path: Path) -> None:
    """Two brokers on one store folder would each load the other's sessions and write over them: the second
    is refused before it serves, while the first keeps the store (and a restart after it ends opens it)."""
    first = restartable()
    first.start()
    pub = Paho(first.port)
    pub.connect()
    t = uid("lock")
    pub.publish(t, b"first", qos=1, retain=True)
    pub.disconnect()
    res = subprocess.run(broker_command() + ["--persistence", str(tmp_path / "store"), "--port", "0"],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2, res.stderr
    assert "in use by another ferhal-broker" in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert first.proc is not None and first.proc.alive()
    first.stop(signal.SIGKILL)  # the kernel lets go of a dead broker's lock
    first.start()
    c = Paho(first.port)
    c.connect()
    c.subscribe((t, 1))
    assert c.expect(1)[0].payload == b"first"
    c.disconnect()


def test_store_files_are_private(tmp_path: Path) -> None:
    """The store holds every retained message and queued payload: other local users must not read what the
    ACL keeps from them (SQLite creates its files 0644 under the usual umask)."""
    import stat

    from ferhal.broker.persist import Store

    old = os.umask(0o022)
    try:
        store = Store(tmp_path / "store", "sync", 1 << 20)
        store.put_retained("a/b", b"secret", 1)
        assert store.commit()
        names = sorted(p.name for p in (tmp_path / "store").iterdir())
        modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "store").iterdir()}
        modes["."] = stat.S_IMODE((tmp_path / "store").stat().st_mode)
        store.close()
    finally:
        os.umask(old)
    assert "ferhal-broker.sqlite3-wal" in names, names  # the write-ahead log is checked too
    assert all(mode & 0o077 == 0 for mode in modes.values()), {k: oct(v) for k, v in modes.items()}
