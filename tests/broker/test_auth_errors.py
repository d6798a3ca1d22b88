"""ferhal-broker's password file: every error of ferhal/broker/auth.py provoked, with the line and the rule named.

The file format (``user:scrypt:N:r:p:salt:hash``, base64) is written out by hand here, not produced by the
module's own writer, except where set_password itself is under test.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from ferhal.broker.auth import load_password_file, parse_password_file, set_password
from ferhal.errors import ConfigError

SALT = "c2FsdHNhbHRzYWx0c2FsdA=="  # base64 of b"saltsaltsaltsalt"
HASH = "AAECAwQFBgcICQoLDA0ODxAREhMUFRYXGBkaGxwdHh8="  # base64 of bytes 0..31
GOOD = f"alice:scrypt:16384:8:1:{SALT}:{HASH}"


def test_a_hand_written_line_parses() -> None:
    users = parse_password_file(f"# users\n\n  {GOOD}  \n")
    h = users["alice"]
    assert (h.n, h.r, h.p, h.salt, h.digest) == (16384, 8, 1, b"saltsaltsaltsalt", bytes(range(32)))


@pytest.mark.parametrize("line, rule", [
    ("alice", "expected user:scrypt:N:r:p:salt:hash"),
    (f"alice:bcrypt:16384:8:1:{SALT}:{HASH}", "expected user:scrypt:N:r:p:salt:hash"),
    (f"alice:scrypt:16384:8:1:{SALT}:{HASH}:extra", "expected user:scrypt:N:r:p:salt:hash"),
    (f"alice:scrypt:16384:8:{SALT}:{HASH}", "expected user:scrypt:N:r:p:salt:hash"),
    (f"alice:scrypt:lots:8:1:{SALT}:{HASH}", "bad number or base64 (invalid literal for int() with base 10: 'lots')"),
    (f"alice:scrypt:16384:8:1:not*base64:{HASH}", "bad number or base64 ("),
    (f"alice:scrypt:16384:8:1:{SALT}:AAE", "bad number or base64 ("),
    (f"alice:scrypt:16383:8:1:{SALT}:{HASH}", "N must be a power of 2 >= 2, r and p >= 1"),
    (f"alice:scrypt:1:8:1:{SALT}:{HASH}", "N must be a power of 2 >= 2, r and p >= 1"),
    (f"alice:scrypt:0:8:1:{SALT}:{HASH}", "N must be a power of 2 >= 2, r and p >= 1"),
    (f"alice:scrypt:16384:0:1:{SALT}:{HASH}", "N must be a power of 2 >= 2, r and p >= 1"),
    (f"alice:scrypt:16384:8:0:{SALT}:{HASH}", "N must be a power of 2 >= 2, r and p >= 1"),
    (f"alice:scrypt:16384:8:1::{HASH}", "N must be a power of 2 >= 2, r and p >= 1"),  # empty salt
    (f"alice:scrypt:16384:8:1:{SALT}:", "N must be a power of 2 >= 2, r and p >= 1"),  # empty hash
])
def test_bad_lines_name_the_line_and_the_rule(line: str, rule: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_password_file(f"# a comment\n{GOOD}\n\n{line}\n", where="users file u.txt")
    assert str(err.value).startswith(f"users file u.txt line 4: {rule}"), str(err.value)
    assert str(err.value).count("\n") == 0


def test_the_smallest_legal_parameters_parse() -> None:
    assert parse_password_file(f"bob:scrypt:2:1:1:{SALT}:{HASH}")["bob"].n == 2


def test_unreadable_and_non_utf8_files(tmp_path: Path) -> None:
    missing = tmp_path / "nope.txt"
    with pytest.raises(ConfigError, match=rf"^users file {re.escape(str(missing))}: cannot read "
                                          r"\(No such file or directory\)$"):
        load_password_file(missing)
    latin = tmp_path / "latin1.txt"
    latin.write_bytes(GOOD.encode() + b"\n# caf\xe9\n")
    with pytest.raises(ConfigError, match=rf"^users file {re.escape(str(latin))}: byte {len(GOOD) + 6} is not "
                                          r"UTF-8 \(the file must be UTF-8 text\)$"):
        load_password_file(latin)
    bad = tmp_path / "bad.txt"
    bad.write_text(f"{GOOD}\ncarol:scrypt:3:8:1:{SALT}:{HASH}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=rf"^users file {re.escape(str(bad))} line 2: N must be a power of 2"):
        load_password_file(bad)


@pytest.mark.parametrize("user, rule", [
    ("", "must be non-empty, without ':' or line breaks, not starting with '#'"),
    ("a:b", "must be non-empty, without ':' or line breaks, not starting with '#'"),
    ("a\nb", "must be non-empty, without ':' or line breaks, not starting with '#'"),
    ("a\rb", "must be non-empty, without ':' or line breaks, not starting with '#'"),
    ("#admin", "must be non-empty, without ':' or line breaks, not starting with '#'"),
    ("a+b", "must not contain '+', '#' or '/' (they would widen %u ACL patterns)"),
    ("a/b", "must not contain '+', '#' or '/' (they would widen %u ACL patterns)"),
    ("a#b", "must not contain '+', '#' or '/' (they would widen %u ACL patterns)"),
])
def test_set_password_refuses_bad_user_names(tmp_path: Path, user: str, rule: str) -> None:
    path = tmp_path / "users.txt"
    with pytest.raises(ConfigError) as err:
        set_password(path, user, "secret")
    assert str(err.value) == f"user name {user!r}: {rule}"
    assert not path.exists()  # nothing written


def test_set_password_refuses_an_empty_password_and_a_broken_file(tmp_path: Path) -> None:
    path = tmp_path / "users.txt"
    with pytest.raises(ConfigError, match=r"^password: must not be empty$"):
        set_password(path, "alice", "")
    assert not path.exists()
    path.write_text(f"{GOOD}\nbroken line\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"line 2: expected user:scrypt:N:r:p:salt:hash$"):
        set_password(path, "bob", "pw")
    assert path.read_text(encoding="utf-8") == f"{GOOD}\nbroken line\n"  # a broken file is never rewritten


def test_set_password_replaces_a_user_and_keeps_the_others(tmp_path: Path) -> None:
    path = tmp_path / "users.txt"
    path.write_text(f"{GOOD}\nbob:scrypt:2:1:1:{SALT}:{HASH}\n", encoding="utf-8")
    set_password(path, "bob", "new")
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[0] == GOOD and len(lines) == 2
    assert lines[1].startswith("bob:scrypt:") and lines[1] != f"bob:scrypt:2:1:1:{SALT}:{HASH}"
    assert os.stat(path).st_mode & 0o777 == 0o600


def test_set_password_cannot_write_names_the_file(tmp_path: Path) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    path = folder / "users.txt"
    (folder / "users.txt.tmp").mkdir()  # where the new file would be written: a folder cannot be unlinked
    with pytest.raises(ConfigError, match=rf"^users file {re.escape(str(path))}: cannot write \("):
        set_password(path, "alice", "pw")
    assert not path.exists()
