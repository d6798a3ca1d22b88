"""Users (a password file of salted scrypt hashes) and per-user topic ACLs.

Password file format, one user a line (``#`` starts a comment)::

    user:scrypt:N:r:p:<salt, base64>:<hash, base64>

N, r, p are scrypt's cost parameters (defaults 16384, 8, 1); salt is 16 random bytes; the hash is
64 bytes of ``hashlib.scrypt(password, salt=salt, n=N, r=r, p=p, dklen=64)``. User names are UTF-8
without ``:`` or line breaks.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import re
from dataclasses import dataclass
from pathlib import Path

from ferhal.broker.config import AclRule, BrokerConfig
from ferhal.broker.topics import covers, matches
from ferhal.errors import ConfigError

SCRYPT_N = 16384
SCRYPT_R = 8
SCRYPT_P = 1
_DKLEN = 64


@dataclass(frozen=True)
class PasswordHash:
    """One stored, salted password hash."""

    n: int
    r: int
    p: int
    salt: bytes
    digest: bytes

    def verify(self, password: bytes) -> bool:
        """True when ``password`` hashes to this digest (constant-time compare)."""
        got = hashlib.scrypt(
            password,
            salt=self.salt,
            n=self.n,
            r=self.r,
            p=self.p,
            dklen=len(self.digest),
            maxmem=256 * 1024 * 1024,
        )
        return hmac.compare_digest(got, self.digest)

    def format(self) -> str:
        """The password-file field for this hash."""
        b64 = base64.b64encode
        return f"scrypt:{self.n}:{self.r}:{self.p}:{b64(self.salt).decode()}:{b64(self.digest).decode()}"


def hash_password(password: bytes, n: int = SCRYPT_N, r: int = SCRYPT_R, p: int = SCRYPT_P) -> PasswordHash:
    """Hash a password with a fresh 16-byte salt."""
    salt = os.urandom(16)
    digest = hashlib.scrypt(password, salt=salt, n=n, r=r, p=p, dklen=_DKLEN, maxmem=256 * 1024 * 1024)
    return PasswordHash(n, r, p, salt, digest)


# A name holding one of these would widen a %u / %c ACL pattern into a wildcard (CVE-2017-7650 class).
PATTERN_UNSAFE = frozenset("+#/")
_SUBST = re.compile("%[uc]")


def _check_user(user: str) -> None:
    if not user or ":" in user or "\n" in user or "\r" in user or user.startswith("#"):
        raise ConfigError(f"user name {user!r}: must be non-empty, without ':' or line breaks, not starting with '#'")
    if PATTERN_UNSAFE.intersection(user):
        raise ConfigError(f"user name {user!r}: must not contain '+', '#' or '/' (they would widen %u ACL patterns)")


def parse_password_file(text: str, where: str = "users file") -> dict[str, PasswordHash]:
    """Parse the password-file text; ConfigError names the line and the rule."""
    users: dict[str, PasswordHash] = {}
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(":")
        if len(parts) != 7 or parts[1] != "scrypt":
            raise ConfigError(f"{where} line {lineno}: expected user:scrypt:N:r:p:salt:hash")
        try:
            n, r, p = int(parts[2]), int(parts[3]), int(parts[4])
            salt = base64.b64decode(parts[5], validate=True)
            digest = base64.b64decode(parts[6], validate=True)
        except ValueError as exc:
            raise ConfigError(f"{where} line {lineno}: bad number or base64 ({exc})") from None
        if n < 2 or n & (n - 1) or r < 1 or p < 1 or not salt or not digest:
            raise ConfigError(f"{where} line {lineno}: N must be a power of 2 >= 2, r and p >= 1")
        users[parts[0]] = PasswordHash(n, r, p, salt, digest)
    return users


def load_password_file(path: str | Path) -> dict[str, PasswordHash]:
    """Read a password file."""
    path = Path(path)
    return parse_password_file(load_text(path), f"users file {path}")


def load_text(path: Path) -> str:
    """A users file's text; ConfigError naming the file when it cannot be read as UTF-8."""
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"users file {path}: cannot read ({exc.strerror or exc})") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"users file {path}: byte {exc.start} is not UTF-8 (the file must be UTF-8 text)") from exc


def set_password(path: str | Path, user: str, password: str) -> None:
    """Add or replace ``user`` in the password file (created with mode 0600 if absent)."""
    _check_user(user)
    if not password:
        raise ConfigError("password: must not be empty")
    path = Path(path)
    lines: list[str] = []
    if path.exists():
        text = load_text(path)
        parse_password_file(text, f"users file {path}")  # refuse to rewrite a broken file
        lines = [ln for ln in text.splitlines() if ln.split(":", 1)[0] != user]
    lines.append(f"{user}:{hash_password(password.encode('utf-8')).format()}")
    tmp = path.with_name(path.name + ".tmp")
    try:
        # O_EXCL after unlinking: a stale tmp file (say mode 0644) would keep its mode under O_CREAT
        tmp.unlink(missing_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write("\n".join(lines) + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        raise ConfigError(f"users file {path}: cannot write ({exc.strerror or exc})") from exc


class Authenticator:
    """Checks CONNECT credentials against the password file (results cached, so scrypt runs once)."""

    def __init__(self, users: dict[str, PasswordHash], allow_anonymous: bool) -> None:
        self.users = users
        self.allow_anonymous = allow_anonymous
        self._ok: dict[tuple[str, bytes], bool] = {}

    def needs_hash(self, username: str | None, password: bytes | None) -> bool:
        """True when checking these credentials costs a scrypt run (so the caller can use a thread)."""
        if username is None or password is None or username not in self.users:
            return False
        return (username, hashlib.sha256(password).digest()) not in self._ok

    def check(self, username: str | None, password: bytes | None) -> int:
        """Return the CONNACK code: 0 accepted, 4 bad user name or password, 5 not authorized."""
        if username is None:
            return 0 if self.allow_anonymous else 5
        entry = self.users.get(username)
        if entry is None or password is None:
            return 4
        key = (username, hashlib.sha256(password).digest())
        if key in self._ok:
            return 0
        if not entry.verify(password):
            return 4
        if len(self._ok) > 4096:
            self._ok.clear()
        self._ok[key] = True  # only successes are cached: every wrong guess pays for scrypt
        return 0


class Acl:
    """Per-user publish/subscribe permissions; without any ACL configured everything is allowed."""

    def __init__(self, users: dict[str, AclRule], default: AclRule | None, anonymous: AclRule | None) -> None:
        self.users = users
        self.default = default
        self.anonymous = anonymous

    @classmethod
    def from_config(cls, cfg: BrokerConfig) -> Acl | None:
        """The ACL of a config, or None when none is configured."""
        if not cfg.acl_enabled:
            return None
        return cls(cfg.acl_users or {}, cfg.acl_default, cfg.acl_anonymous)

    def _rule(self, username: str | None) -> AclRule | None:
        if username is None:
            return self.anonymous if self.anonymous is not None else self.default
        return self.users.get(username, self.default)

    @staticmethod
    def _expand(pattern: str, username: str | None, client_id: str) -> str | None:
        """The pattern with %u / %c substituted; None (the pattern is denied) when the name it needs is
        missing or holds '+', '#' or '/', which would turn the pattern into a wider filter."""
        if "%u" in pattern and (username is None or PATTERN_UNSAFE.intersection(username)):
            return None
        if "%c" in pattern and PATTERN_UNSAFE.intersection(client_id):
            return None
        if "%" not in pattern:
            return pattern
        names = {"%u": username, "%c": client_id}
        # one pass: a name holding "%c" or "%u" stays literal text, never substituted again
        return _SUBST.sub(lambda m: names[m.group(0)] or "", pattern)

    def can_publish(self, username: str | None, client_id: str, topic: str) -> bool:
        """True when the user may publish to ``topic``."""
        rule = self._rule(username)
        if rule is None:
            return False
        for pat in rule.publish:
            p = self._expand(pat, username, client_id)
            if p is not None and matches(p, topic):
                return True
        return False

    def can_subscribe(self, username: str | None, client_id: str, topic_filter: str) -> bool:
        """True when every topic ``topic_filter`` can match is allowed to the user."""
        rule = self._rule(username)
        if rule is None:
            return False
        for pat in rule.subscribe:
            p = self._expand(pat, username, client_id)
            if p is not None and covers(p, topic_filter):
                return True
        return False
