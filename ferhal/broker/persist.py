"""The broker's persistence store: retained messages, persistent sessions and their QoS 1/2 state in SQLite.

Changes are collected in memory and written in one transaction per commit; a message queued and
acknowledged between two commits never touches the disk. In ``sync`` mode the caller commits (with
``synchronous=FULL``) before it acknowledges; in ``interval`` mode a timer commits every few seconds.
"""

from __future__ import annotations

import fcntl
import logging
import os
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ferhal.errors import ConfigError

log = logging.getLogger("ferhal.broker")

FILE_NAME = "ferhal-broker.sqlite3"
LOCK_NAME = "ferhal-broker.lock"  # held (flock) while a broker has the store open; the kernel drops it on death
SCHEMA_VERSION = 1
_SCHEMA = """
CREATE TABLE IF NOT EXISTS retained(topic TEXT PRIMARY KEY, payload BLOB NOT NULL, qos INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS sessions(client_id TEXT PRIMARY KEY);
CREATE TABLE IF NOT EXISTS subs(client_id TEXT NOT NULL, filter TEXT NOT NULL, qos INTEGER NOT NULL,
                                PRIMARY KEY(client_id, filter));
CREATE TABLE IF NOT EXISTS msgs(id INTEGER PRIMARY KEY, client_id TEXT NOT NULL, topic TEXT NOT NULL,
                                payload BLOB NOT NULL, qos INTEGER NOT NULL, retain INTEGER NOT NULL,
                                pid INTEGER, state TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS msgs_by_client ON msgs(client_id, id);
CREATE TABLE IF NOT EXISTS incoming(client_id TEXT NOT NULL, pid INTEGER NOT NULL, PRIMARY KEY(client_id, pid));
CREATE TABLE IF NOT EXISTS wills(serial INTEGER PRIMARY KEY, client_id TEXT NOT NULL, username TEXT,
                                 topic TEXT NOT NULL, payload BLOB NOT NULL, qos INTEGER NOT NULL,
                                 retain INTEGER NOT NULL);
"""
_DEL_SESSION = [
    "DELETE FROM sessions WHERE client_id=?",
    "DELETE FROM subs WHERE client_id=?",
    "DELETE FROM msgs WHERE client_id=?",
    "DELETE FROM incoming WHERE client_id=?",
]


@dataclass
class StoredMessage:
    """One QoS 1/2 delivery owed to a persistent session: queued, or in flight with its packet id."""

    id: int
    topic: str
    payload: bytes
    qos: int
    retain: bool
    pid: int | None
    state: str  # "queued", "publish" (awaiting PUBACK/PUBREC) or "pubrel" (awaiting PUBCOMP)


@dataclass
class StoredSession:
    """A persistent session as read back from the store."""

    client_id: str
    subscriptions: dict[str, int] = field(default_factory=dict)
    messages: list[StoredMessage] = field(default_factory=list)
    incoming_qos2: set[int] = field(default_factory=set)


class StoreFull(Exception):
    """The store reached max_bytes, or the disk is full."""


class Store:
    """A SQLite file in ``directory``; every write goes through ``commit``."""

    def __init__(self, directory: Path, mode: str, max_bytes: int) -> None:
        self.directory = Path(directory)
        self.mode = mode
        self.max_bytes = max_bytes
        self.path = self.directory / FILE_NAME
        try:
            self.directory.mkdir(mode=0o700, parents=True, exist_ok=True)  # a new folder is private
        except OSError as exc:
            raise ConfigError(f"persistence path {self.directory}: cannot create ({exc.strerror or exc})") from exc
        self._lock_fd = self._lock()
        try:
            self._open()
        except BaseException:
            self._release()
            raise

    def _lock(self) -> int:
        """An exclusive lock on the store folder: two brokers would load and overwrite each other's sessions."""
        lock = self.directory / LOCK_NAME
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o600)
        except OSError as exc:
            raise ConfigError(f"persistence lock {lock}: cannot open ({exc.strerror or exc})") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise ConfigError(f"persistence store {self.directory} is in use by another ferhal-broker: stop it, "
                              "or give this one its own folder") from None
        return fd

    def _release(self) -> None:
        db = getattr(self, "db", None)
        if db is not None:
            db.close()
        if self._lock_fd >= 0:
            os.close(self._lock_fd)  # closing the descriptor drops the flock
            self._lock_fd = -1

    def _open(self) -> None:
        """Open (or create) the SQLite file and the in-memory change lists; ConfigError when it is unusable."""
        max_bytes, mode = self.max_bytes, self.mode
        try:
            # Created 0600 before SQLite opens it (its -wal and -shm files take the same mode): the store holds
            # retained and queued payloads the ACL keeps from other users. A link planted there is refused.
            os.close(os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o600))
        except OSError as exc:
            raise ConfigError(f"persistence store {self.path}: cannot open ({exc.strerror or exc}); "
                              "move it away to start empty") from exc
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute(f"PRAGMA synchronous={'FULL' if mode == 'sync' else 'NORMAL'}")
            version = self.db.execute("PRAGMA user_version").fetchone()[0]
            if version not in (0, SCHEMA_VERSION):
                raise ConfigError(f"persistence store {self.path}: schema version {version}, this broker reads "
                                  f"{SCHEMA_VERSION}; move the file away to start empty")
            self.db.executescript(_SCHEMA)
            self.db.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            page = self.db.execute("PRAGMA page_size").fetchone()[0]
            self.db.execute(f"PRAGMA max_page_count={max(16, max_bytes // page)}")
            self.db.execute("PRAGMA quick_check").fetchone()
        except sqlite3.DatabaseError as exc:
            raise ConfigError(f"persistence store {self.path}: cannot open ({exc}); "
                              "move the file away to start empty") from exc
        self._next_will = (self.db.execute("SELECT max(serial) FROM wills").fetchone()[0] or 0) + 1
        row = self.db.execute("SELECT max(id) FROM msgs").fetchone()
        self._next_id = (row[0] or 0) + 1
        self._ops: list[tuple[str, tuple[Any, ...]]] = []  # sessions, subs, incoming, retained: in order
        self._ins: dict[int, tuple[str, Any]] = {}  # deliveries not yet written: id -> (client id, Delivery)
        self.flushed = self._next_id - 1  # every id up to this one went into a commit already
        self._upd: dict[int, tuple[int | None, str]] = {}
        self._del: set[int] = set()
        self.urgent = False  # something a client will be told is stored (sync mode commits it at once)
        self.failures = 0
        self._last_error = 0.0

    # -- reading (at start) ----------------------------------------------------------------------

    def load(self) -> tuple[list[tuple[str, bytes, int]], list[StoredSession]]:
        """The retained messages (topic, payload, qos) and the persistent sessions, oldest message first."""
        db = self.db
        retained = [(t, bytes(p), q) for t, p, q in db.execute("SELECT topic, payload, qos FROM retained")]
        sessions = {cid: StoredSession(cid) for (cid,) in db.execute("SELECT client_id FROM sessions")}
        for cid, f, q in db.execute("SELECT client_id, filter, qos FROM subs"):
            if cid in sessions:
                sessions[cid].subscriptions[f] = q
        rows = db.execute("SELECT id, client_id, topic, payload, qos, retain, pid, state FROM msgs ORDER BY id")
        for mid, cid, topic, payload, q, retain, pid, state in rows:
            if cid in sessions:
                sessions[cid].messages.append(StoredMessage(mid, topic, bytes(payload), q, bool(retain), pid, state))
        for cid, pid in db.execute("SELECT client_id, pid FROM incoming"):
            if cid in sessions:
                sessions[cid].incoming_qos2.add(pid)
        return retained, list(sessions.values())

    def take_wills(self) -> list[tuple[str, str | None, str, bytes, int, bool]]:
        """The wills of connections that were open when the last run ended without a clean stop (client id,
        user name, topic, payload, qos, retain), forgotten at the next commit: they are published once."""
        rows = self.db.execute("SELECT client_id, username, topic, payload, qos, retain FROM wills ORDER BY serial")
        wills = [(c, u, t, bytes(p), q, bool(r)) for c, u, t, p, q, r in rows]
        self._ops.append(("DELETE FROM wills", ()))
        return wills

    # -- changes ---------------------------------------------------------------------------------

    def put_will(self, client_id: str, username: str | None, topic: str, payload: bytes, qos: int,
                 retain: bool) -> int:
        """Remember a live connection's will (published on the next start if this run crashes); its serial."""
        serial = self._next_will
        self._next_will = serial + 1
        self._ops.append(("INSERT OR REPLACE INTO wills VALUES (?, ?, ?, ?, ?, ?, ?)",
                          (serial, client_id, username, topic, payload, qos, int(retain))))
        self.urgent = True
        return serial

    def del_will(self, serial: int) -> None:
        """The connection ended (its will published or discarded): forget it."""
        self._ops.append(("DELETE FROM wills WHERE serial=?", (serial,)))
        self.urgent = True  # a goodbye not yet written would become a false will after a crash

    def del_wills(self) -> None:
        """A clean stop: no connection ended abnormally, so no will is due at the next start."""
        self._ops.append(("DELETE FROM wills", ()))

    @property
    def dirty(self) -> bool:
        """True when changes wait for a commit."""
        return bool(self._ops or self._ins or self._upd or self._del)

    def put_retained(self, topic: str, payload: bytes, qos: int) -> None:
        self._ops.append(("INSERT OR REPLACE INTO retained VALUES (?, ?, ?)", (topic, payload, qos)))
        self.urgent = True

    def del_retained(self, topic: str) -> None:
        self._ops.append(("DELETE FROM retained WHERE topic=?", (topic,)))
        self.urgent = True

    def put_session(self, client_id: str) -> None:
        self._ops.append(("INSERT OR IGNORE INTO sessions VALUES (?)", (client_id,)))
        self.urgent = True

    def del_session(self, client_id: str) -> None:
        """Forget a session with its subscriptions, messages and QoS 2 ids."""
        for mid in [mid for mid, (cid, _d) in self._ins.items() if cid == client_id]:
            del self._ins[mid]
            self._upd.pop(mid, None)
        for sql in _DEL_SESSION:
            self._ops.append((sql, (client_id,)))

    def put_sub(self, client_id: str, topic_filter: str, qos: int) -> None:
        self._ops.append(("INSERT OR REPLACE INTO subs VALUES (?, ?, ?)", (client_id, topic_filter, qos)))
        self.urgent = True

    def del_sub(self, client_id: str, topic_filter: str) -> None:
        self._ops.append(("DELETE FROM subs WHERE client_id=? AND filter=?", (client_id, topic_filter)))

    def add_incoming(self, client_id: str, pid: int) -> None:
        self._ops.append(("INSERT OR IGNORE INTO incoming VALUES (?, ?)", (client_id, pid)))
        self.urgent = True

    def del_incoming(self, client_id: str, pid: int) -> None:
        self._ops.append(("DELETE FROM incoming WHERE client_id=? AND pid=?", (client_id, pid)))

    def new_msg(self, client_id: str, delivery: Any) -> int:
        """Record a QoS 1/2 delivery (a sessions.Delivery) owed to a persistent session; returns its id. Its
        row is built at commit time from the delivery's state then, so changes before it cost nothing."""
        mid = self._next_id
        self._next_id = mid + 1
        self._ins[mid] = (client_id, delivery)
        self.urgent = True
        return mid

    def set_msg(self, delivery: Any) -> None:
        """A delivery was sent (state ``publish``) or its PUBREC came (``pubrel``)."""
        mid = delivery.rid
        if mid > self.flushed:
            pass  # not written yet: the row will carry the delivery's state
        else:
            self._upd[mid] = (delivery.pid or None, delivery.state)
        if delivery.state == "pubrel":
            self.urgent = True  # once PUBREL is sent the PUBLISH must never be re-sent (spec 4.3.3)

    def del_msg(self, mid: int) -> None:
        """A delivery was acknowledged (or dropped): forget it."""
        if mid > self.flushed:
            self._ins.pop(mid, None)
        else:
            self._del.add(mid)
            self._upd.pop(mid, None)

    # -- writing ---------------------------------------------------------------------------------

    def commit(self) -> bool:
        """Write every change in one transaction; False (logged) when the store is full or unwritable."""
        if not self.dirty:
            self.urgent = False
            return True
        ops, pending, upd, dels = self._ops, self._ins, self._upd, self._del
        self._ops, self._ins, self._upd, self._del = [], {}, {}, set()
        self.urgent = False
        self.flushed = self._next_id - 1
        ins = [(mid, cid, d.message.topic, d.message.payload, d.qos, int(d.retain), d.pid or None, d.state)
               for mid, (cid, d) in pending.items()]
        try:
            self._write(ops, ins, upd, dels)
            return True
        except sqlite3.Error as exc:
            self.failures += 1
            self._report(exc)
        # Keep what frees or changes little (deletions, state); drop what grows the store.
        keep = [(sql, args) for sql, args in ops if sql.startswith("DELETE")]
        try:
            self._write(keep, [], upd, dels)
        except sqlite3.Error as exc:
            self._report(exc)
        return False

    def _write(self, ops: list[tuple[str, tuple[Any, ...]]], ins: list[tuple[Any, ...]],
               upd: dict[int, tuple[int | None, str]], dels: set[int]) -> None:
        db = self.db
        try:
            db.execute("BEGIN")
            for sql, args in ops:
                db.execute(sql, args)
            if ins:
                db.executemany("INSERT OR REPLACE INTO msgs VALUES (?, ?, ?, ?, ?, ?, ?, ?)", ins)
            if upd:
                db.executemany("UPDATE msgs SET pid=?, state=? WHERE id=?", [(p, s, m) for m, (p, s) in upd.items()])
            if dels:
                db.executemany("DELETE FROM msgs WHERE id=?", [(m,) for m in dels])
            db.execute("COMMIT")
        except sqlite3.Error:
            if db.in_transaction:
                db.execute("ROLLBACK")
            raise

    def _report(self, exc: sqlite3.Error) -> None:
        now = time.monotonic()
        if now - self._last_error < 10.0:
            return
        self._last_error = now
        if "full" in str(exc):
            log.error("persistence store %s is full (max_bytes %d or the disk): new QoS 1/2 messages and retained "
                      "messages are not stored and not acknowledged; free space or raise [persistence] max_bytes",
                      self.path, self.max_bytes)
        else:
            log.error("persistence store %s: write failed (%s); changes not stored", self.path, exc)

    def close(self) -> None:
        """Write what is pending and close the file."""
        self.commit()
        try:
            self.db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        except sqlite3.Error:
            pass
        self._release()
