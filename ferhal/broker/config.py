"""Broker settings: defaults, and loading them from a TOML file with every key checked."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ferhal.errors import ConfigError

from .codec import DEFAULT_MAX_PACKET


@dataclass
class AclRule:
    """Topic filters one user may publish to and subscribe to (``%u`` = user name, ``%c`` = client id)."""

    publish: list[str] = field(default_factory=list)
    subscribe: list[str] = field(default_factory=list)


@dataclass
class BrokerConfig:
    """Every setting of ferhal-broker; the TOML file mirrors these names (see README, broker)."""

    host: str = "127.0.0.1"
    port: int = 1883
    plain: bool = True  # open the plain-TCP listener (false: TLS only)
    # limits
    max_packet_size: int = DEFAULT_MAX_PACKET  # 24,069,640: a raw frame of the default 8 MP budget fits
    max_connections: int = 1024
    max_queued_messages: int = 1000
    max_inflight: int = 20
    connect_timeout: float = 5.0
    max_pending: int = 256  # connections that have not sent CONNECT yet; a new one evicts the oldest
    write_stall_timeout: float | None = None  # None: 1.5 x the client's keep-alive, 30 s without one
    max_retained: int = 100_000
    max_sessions: int = 10_000  # live + offline persistent; the oldest offline one is evicted for a new one
    max_subscriptions: int = 10_000  # topic filters per client; beyond it SUBACK 0x80
    # $SYS
    sys_interval: float = 10.0
    # persistence (README, broker): off without a path; with one, "sync" unless mode says otherwise
    persistence_path: Path | None = None
    persistence_mode: str | None = None  # "off" | "interval" | "sync"
    persistence_interval: float = 1.0
    persistence_max_bytes: int = 1 << 30
    # auth
    users_file: Path | None = None
    allow_anonymous: bool | None = None  # None: true without a users file, false with one
    # tls
    tls_port: int = 8883
    tls_certfile: Path | None = None
    tls_keyfile: Path | None = None
    # acl: None = everything allowed
    acl_users: dict[str, AclRule] | None = None
    acl_default: AclRule | None = None
    acl_anonymous: AclRule | None = None

    @property
    def anonymous_allowed(self) -> bool:
        """Whether clients without a user name may connect."""
        if self.allow_anonymous is not None:
            return self.allow_anonymous
        return self.users_file is None

    @property
    def persistence(self) -> str:
        """The effective persistence mode: "off", "interval" or "sync"."""
        if self.persistence_path is None:
            return "off"
        return self.persistence_mode or "sync"

    @property
    def tls_enabled(self) -> bool:
        """True when a certificate is configured."""
        return self.tls_certfile is not None

    @property
    def acl_enabled(self) -> bool:
        """True when any ACL table was configured."""
        return self.acl_users is not None or self.acl_default is not None or self.acl_anonymous is not None

    def validate(self) -> BrokerConfig:
        """Check ranges; raise ConfigError naming the field, the value and the rule."""
        if not self.host.strip():
            # asyncio's create_server reads an empty host as "every interface": never by accident
            raise ConfigError(f"host: {self.host!r} is empty; give an address (0.0.0.0 for every interface)")
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"port: {self.port} is not in 0..65535")
        if not 0 <= self.tls_port <= 65535:
            raise ConfigError(f"tls.port: {self.tls_port} is not in 0..65535")
        for name in (
            "max_packet_size",
            "max_connections",
            "max_queued_messages",
            "max_inflight",
            "max_retained",
            "max_sessions",
            "max_subscriptions",
        ):
            v = getattr(self, name)
            if v < 1:
                raise ConfigError(f"limits.{name}: {v} must be at least 1")
        if self.max_packet_size > 268_435_460:
            raise ConfigError(f"limits.max_packet_size: {self.max_packet_size} is over MQTT's 268435460")
        if self.max_inflight > 65535:
            raise ConfigError(f"limits.max_inflight: {self.max_inflight} must be at most 65535")
        if self.max_pending < 1:
            raise ConfigError(f"limits.max_pending: {self.max_pending} must be at least 1")
        if self.write_stall_timeout is not None and self.write_stall_timeout <= 0:
            raise ConfigError(f"limits.write_stall_timeout: {self.write_stall_timeout} must be > 0")
        if self.connect_timeout <= 0:
            raise ConfigError(f"limits.connect_timeout: {self.connect_timeout} must be > 0")
        if self.sys_interval < 0:
            raise ConfigError(f"sys.interval: {self.sys_interval} must be >= 0 (0 disables $SYS)")
        if self.persistence_mode not in (None, "off", "interval", "sync"):
            raise ConfigError(f"persistence.mode: {self.persistence_mode!r} is not one of off, interval, sync")
        if self.persistence_mode in ("interval", "sync") and self.persistence_path is None:
            raise ConfigError(f"persistence.mode = {self.persistence_mode!r} needs persistence.path (a folder)")
        if not self.persistence_interval > 0:
            raise ConfigError(f"persistence.interval_s: {self.persistence_interval} must be > 0")
        if self.persistence_max_bytes < 65536:
            raise ConfigError(f"persistence.max_bytes: {self.persistence_max_bytes} must be at least 65536")
        if (self.tls_certfile is None) != (self.tls_keyfile is None):
            raise ConfigError("tls: certfile and keyfile must be given together")
        if not self.plain and not self.tls_enabled:
            raise ConfigError("plain: false needs [tls] certfile/keyfile, or the broker has no listener")
        return self


# TOML layout: table -> {key: (config field, type)}
_SCHEMA: dict[str, dict[str, tuple[str, type | tuple[type, ...]]]] = {
    "": {"host": ("host", str), "port": ("port", int), "plain": ("plain", bool)},
    "limits": {
        "max_packet_size": ("max_packet_size", int),
        "max_connections": ("max_connections", int),
        "max_queued_messages": ("max_queued_messages", int),
        "max_inflight": ("max_inflight", int),
        "connect_timeout": ("connect_timeout", (int, float)),
        "max_pending": ("max_pending", int),
        "write_stall_timeout": ("write_stall_timeout", (int, float)),
        "max_retained": ("max_retained", int),
        "max_sessions": ("max_sessions", int),
        "max_subscriptions": ("max_subscriptions", int),
    },
    "sys": {"interval": ("sys_interval", (int, float))},
    "persistence": {
        "path": ("persistence_path", str),
        "mode": ("persistence_mode", str),
        "interval_s": ("persistence_interval", (int, float)),
        "max_bytes": ("persistence_max_bytes", int),
    },
    "auth": {"users_file": ("users_file", str), "allow_anonymous": ("allow_anonymous", bool)},
    "tls": {"port": ("tls_port", int), "certfile": ("tls_certfile", str), "keyfile": ("tls_keyfile", str)},
}
_PATHS = {"users_file", "tls_certfile", "tls_keyfile", "persistence_path"}


def _rule(where: str, raw: Any) -> AclRule:
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: must be a table with publish/subscribe lists")
    rule = AclRule()
    for key, value in raw.items():
        if key not in ("publish", "subscribe"):
            raise ConfigError(f"{where}.{key}: unknown key (allowed: publish, subscribe)")
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise ConfigError(f"{where}.{key}: {value!r} must be a list of non-empty topic filters")
        setattr(rule, key, list(value))
    return rule


def load_config(path: str | Path, base: BrokerConfig | None = None) -> BrokerConfig:
    """Read a TOML config file over ``base`` (defaults); relative paths are relative to the file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"config {path}: cannot read ({exc.strerror})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {path}: not valid TOML ({exc})") from exc
    cfg = dataclasses.replace(base) if base else BrokerConfig()
    for key, value in data.items():
        if key in _SCHEMA and key != "":
            if not isinstance(value, dict):
                raise ConfigError(f"config {path}: [{key}] must be a table")
            table, prefix = value, key + "."
            schema = _SCHEMA[key]
        elif key == "acl":
            _load_acl(cfg, value, path)
            continue
        elif key == "bridge":  # [[bridge]] sections: read and checked by ferhal.broker.bridge
            continue
        else:
            table, prefix, schema = {key: value}, "", _SCHEMA[""]
        for k, v in table.items():
            if k not in schema:
                raise ConfigError(f"config {path}: {prefix}{k} is not a known setting")
            name, typ = schema[k]
            if isinstance(v, bool) and typ is not bool or not isinstance(v, typ):
                raise ConfigError(f"config {path}: {prefix}{k} = {v!r} has the wrong type")
            if name in _PATHS:
                v = (path.parent / str(v)).resolve()
            setattr(cfg, name, v)
    try:
        return cfg.validate()
    except ConfigError as exc:
        raise ConfigError(f"config {path}: {exc}") from None


def _load_acl(cfg: BrokerConfig, acl: Any, path: Path) -> None:
    if not isinstance(acl, dict):
        raise ConfigError(f"config {path}: [acl] must be a table")
    for key, value in acl.items():
        if key == "default":
            cfg.acl_default = _rule(f"config {path}: acl.default", value)
        elif key == "anonymous":
            cfg.acl_anonymous = _rule(f"config {path}: acl.anonymous", value)
        elif key == "users":
            if not isinstance(value, dict):
                raise ConfigError(f"config {path}: [acl.users] must be a table of users")
            cfg.acl_users = {user: _rule(f"config {path}: acl.users.{user}", rule) for user, rule in value.items()}
        else:
            raise ConfigError(f"config {path}: acl.{key} is not known (allowed: default, anonymous, users)")
    if cfg.acl_users is None:
        cfg.acl_users = {}
