"""The persistence store's error paths, in process: each user-visible failure is one clear message, and a full
store keeps serving (it refuses what it cannot keep and still applies what frees space)."""

from __future__ import annotations

import logging
import os
import sqlite3
from pathlib import Path

import pytest

from ferhal.broker.persist import FILE_NAME, LOCK_NAME, Store
from ferhal.errors import ConfigError


def test_a_folder_that_cannot_be_made_is_a_config_error(tmp_path: Path) -> None:
    (tmp_path / "a-file").write_text("not a folder")
    with pytest.raises(ConfigError, match=r"persistence path .*a-file/store: cannot create"):
        Store(tmp_path / "a-file" / "store", "sync", 1 << 20)


def test_a_planted_lock_link_is_refused(tmp_path: Path) -> None:
    os.symlink(tmp_path / "elsewhere", tmp_path / LOCK_NAME)
    with pytest.raises(ConfigError, match=rf"persistence lock .*{LOCK_NAME}: cannot open"):
        Store(tmp_path, "sync", 1 << 20)
    assert not (tmp_path / "elsewhere").exists()  # nothing was created through the link


def test_a_planted_store_link_is_refused(tmp_path: Path) -> None:
    os.symlink(tmp_path / "elsewhere", tmp_path / FILE_NAME)
    with pytest.raises(ConfigError, match=rf"persistence store .*{FILE_NAME}: cannot open .*move it away"):
        Store(tmp_path, "sync", 1 << 20)
    assert not (tmp_path / "elsewhere").exists()


def test_a_newer_schema_is_refused_and_the_lock_let_go(tmp_path: Path) -> None:
    db = sqlite3.connect(tmp_path / FILE_NAME)
    db.execute("PRAGMA user_version=99")
    db.close()
    with pytest.raises(ConfigError, match="schema version 99, this broker reads 1; move the file away"):
        Store(tmp_path, "sync", 1 << 20)
    with pytest.raises(ConfigError, match="schema version 99"):  # the failed open released its lock: same error
        Store(tmp_path, "sync", 1 << 20)


def test_a_second_store_on_one_folder_is_refused(tmp_path: Path) -> None:
    first = Store(tmp_path, "sync", 1 << 20)
    try:
        with pytest.raises(ConfigError, match="is in use by another ferhal-broker"):
            Store(tmp_path, "sync", 1 << 20)
    finally:
        first.close()
    Store(tmp_path, "sync", 1 << 20).close()  # free again once the first is closed


def test_a_full_store_says_so_once_refuses_growth_and_still_deletes(tmp_path: Path, caplog) -> None:
    store = Store(tmp_path, "sync", 64 * 1024)  # the floor: 16 pages
    store.put_retained("keep/0", b"k" * 1000, 1)
    assert store.commit()
    caplog.set_level(logging.ERROR, logger="ferhal.broker")
    for i in range(40):  # 40 x 8 KiB cannot fit in 64 KiB
        store.put_retained(f"big/{i}", bytes([i]) * 8192, 1)
    store.del_retained("keep/0")  # in the same batch: a deletion is applied even though the batch fails
    assert store.commit() is False
    assert store.failures == 1
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "is full (max_bytes 65536 or the disk)" in errors[0], errors
    store.put_retained("big/again", b"x" * 60000, 1)
    assert store.commit() is False  # still full ...
    assert len([r for r in caplog.records if r.levelno == logging.ERROR]) == 1  # ... and said once per 10 s
    store.close()
    db = sqlite3.connect(tmp_path / FILE_NAME)
    assert db.execute("SELECT topic FROM retained").fetchall() == []  # keep/0 deleted, no big/* stored
    db.close()


def test_a_write_that_fails_for_another_reason_names_it(tmp_path: Path, caplog) -> None:
    store = Store(tmp_path, "sync", 1 << 20)
    store.db.execute("DROP TABLE retained")  # a store damaged under the broker: writes to it fail
    caplog.set_level(logging.ERROR, logger="ferhal.broker")
    store.put_retained("a/b", b"v", 0)
    assert store.commit() is False
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and "write failed (no such table: retained); changes not stored" in errors[0], errors
    store.close()


def test_forgetting_a_session_drops_its_unwritten_messages(tmp_path: Path) -> None:
    from ferhal.broker.sessions import Delivery, Message

    store = Store(tmp_path, "interval", 1 << 20)
    store.put_session("c1")
    store.put_session("c2")
    for cid in ("c1", "c2"):
        d = Delivery(Message("t", cid.encode(), 1), 1)
        d.rid = store.new_msg(cid, d)
    store.del_session("c1")  # before the commit: its message never reaches the file
    assert store.commit()
    store.close()
    db = sqlite3.connect(tmp_path / FILE_NAME)
    assert db.execute("SELECT client_id, payload FROM msgs").fetchall() == [("c2", b"c2")]
    assert db.execute("SELECT client_id FROM sessions").fetchall() == [("c2",)]
    db.close()
