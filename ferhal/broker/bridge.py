"""Bridges between sites: ``[[bridge]]`` sections of ferhal-broker's config copy topics to and from a remote broker.

Each bridge is two bus connections held by the broker process, one to this broker and one to the
remote (any MQTT 3.1.1 broker: ferhal-broker, mosquitto, RabbitMQ), each with the bus client's
reconnect with backoff, TLS and credentials from the URL, and TCP keep-alive. A message on a
bridged pattern is republished on the other side unchanged (payload, retain flag) at the topic's
QoS, its topic's ``local_prefix`` swapped for ``remote_prefix`` (or back). While the remote is
unreachable, QoS 1/2 messages wait in the remote connection's queue (at most ``queue``) and go out
after the reconnect; QoS 0 messages of that time are lost. Loops (a ``both`` topic coming back from
the side it was just sent to) are cut by remembering what the bridge itself sent, for ``echo_s``.
"""

from __future__ import annotations

import hashlib
import logging
import re
import threading
import time
import tomllib
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ferhal.bus.topics import check_pattern
from ferhal.bus.url import parse_url
from ferhal.errors import ConfigError

log = logging.getLogger(__name__)

DIRECTIONS = ("out", "in", "both")
_NAME = re.compile(r"^[a-z0-9_-]{1,32}$")
#: the settings of a [[bridge]] and of its [[bridge.topics]], with their types and defaults
BRIDGE_KEYS: dict[str, tuple[type, Any]] = {
    "name": (str, None), "remote": (str, None), "local": (str, ""), "topics": (list, None),
    "reconnect_max": (float, 30.0), "queue": (int, 10000), "echo_s": (float, 30.0),
}
TOPIC_KEYS: dict[str, tuple[type, Any]] = {
    "pattern": (str, None), "direction": (str, "both"), "qos": (int, 1), "local_prefix": (str, ""),
    "remote_prefix": (str, ""),
}
#: at most this many remembered sends per side for loop prevention (the oldest forgotten first)
MAX_ECHOES = 10000


@dataclass(frozen=True)
class BridgeTopic:
    """One bridged pattern: where it goes, at which QoS, and the topic prefixes on each side."""

    pattern: str
    direction: str = "both"
    qos: int = 1
    local_prefix: str = ""
    remote_prefix: str = ""


@dataclass(frozen=True)
class BridgeConfig:
    """One ``[[bridge]]`` section."""

    name: str
    remote: str
    topics: tuple[BridgeTopic, ...]
    local: str = ""
    reconnect_max: float = 30.0
    queue: int = 10000
    echo_s: float = 30.0


def _typed(where: str, table: Any, keys: dict[str, tuple[type, Any]]) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ConfigError(f"{where} must be a table")
    out = {}
    for k, v in table.items():
        if k not in keys:
            raise ConfigError(f"{where}: {k} is not a known setting (known: {', '.join(keys)})")
        typ = keys[k][0]
        if typ is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if isinstance(v, bool) or not isinstance(v, typ):
            raise ConfigError(f"{where}: {k} = {v!r} has the wrong type (want {typ.__name__})")
        out[k] = v
    for k, (_typ, default) in keys.items():
        if k not in out:
            if default is None:
                raise ConfigError(f"{where}: {k} is required")
            out[k] = default
    return out


def parse_bridges(data: Any, where: str = "config") -> list[BridgeConfig]:
    """The ``bridge`` array of a parsed config file, checked; ConfigError names the first bad setting."""
    if data is None:
        return []
    if not isinstance(data, list):
        raise ConfigError(f"{where}: bridge must be an array of tables ([[bridge]])")
    bridges, names = [], set()
    for i, table in enumerate(data):
        at = f"{where}: [[bridge]] #{i + 1}"
        b = _typed(at, table, BRIDGE_KEYS)
        if not _NAME.match(b["name"]) or b["name"] in names:
            raise ConfigError(f"{at}: name = {b['name']!r} must be 1-32 of [a-z0-9_-] and unique")
        names.add(b["name"])
        for key in ("remote", "local"):
            if b[key]:
                try:
                    parse_url(b[key])
                except ConfigError as exc:
                    raise ConfigError(f"{at}: {key}: {exc}") from None
        if not 0 < b["reconnect_max"] <= 3600 or not 1 <= b["queue"] <= 1_000_000 or not 0 < b["echo_s"] <= 3600:
            raise ConfigError(f"{at}: reconnect_max must be in (0, 3600] s, queue 1..1000000, echo_s in (0, 3600] s")
        if not b["topics"]:
            raise ConfigError(f"{at}: topics must list at least one [[bridge.topics]]")
        topics = []
        for j, t in enumerate(b["topics"]):
            tat = f"{at} topics #{j + 1}"
            t = _typed(tat, t, TOPIC_KEYS)
            if t["direction"] not in DIRECTIONS:
                raise ConfigError(f"{tat}: direction = {t['direction']!r}: must be one of {', '.join(DIRECTIONS)}")
            if t["qos"] not in (0, 1, 2):
                raise ConfigError(f"{tat}: qos = {t['qos']!r}: MQTT QoS is 0, 1 or 2")
            for side in ("local_prefix", "remote_prefix"):
                if any(c in t[side] for c in "+#\0"):
                    raise ConfigError(f"{tat}: {side} = {t[side]!r} must not hold + # or NUL")
                try:
                    check_pattern(t[side] + t["pattern"])
                except Exception as exc:
                    raise ConfigError(f"{tat}: {side} + pattern: {exc}") from None
            topics.append(BridgeTopic(**t))
        bridges.append(BridgeConfig(name=b["name"], remote=b["remote"], local=b["local"], topics=tuple(topics),
                                    reconnect_max=b["reconnect_max"], queue=b["queue"], echo_s=b["echo_s"]))
    return bridges


def load_bridges(path: str | Path) -> list[BridgeConfig]:
    """The ``[[bridge]]`` sections of a ferhal-broker config file (the file is read again: the broker's own
    reader skips them)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"config {path}: {exc}") from None
    return parse_bridges(data.get("bridge"), f"config {path}")


def _fingerprint(topic: str, payload: bytes) -> bytes:
    return hashlib.blake2b(topic.encode() + b"\0" + payload, digest_size=16).digest()


@dataclass
class _Echoes:
    """What the bridge sent to one side lately: a message arriving from that side with the same topic and
    payload is the bridge's own copy coming back, and is dropped once."""

    ttl: float
    seen: OrderedDict[bytes, float] = field(default_factory=OrderedDict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def sent(self, fp: bytes) -> None:
        with self.lock:
            self.seen[fp] = time.monotonic() + self.ttl
            self.seen.move_to_end(fp)
            while len(self.seen) > MAX_ECHOES:
                self.seen.popitem(last=False)

    def is_echo(self, fp: bytes) -> bool:
        now = time.monotonic()
        with self.lock:
            while self.seen:
                first, until = next(iter(self.seen.items()))
                if until >= now:
                    break
                del self.seen[first]
            return self.seen.pop(fp, None) is not None


class Bridge:
    """One running bridge: ``start()`` connects both sides (the remote may be down: it keeps trying)."""

    def __init__(self, cfg: BridgeConfig, local_url: str) -> None:
        self.cfg = cfg
        self.local_url = cfg.local or local_url
        self.local: Any = None
        self.remote: Any = None
        self.forwarded = {"out": 0, "in": 0}
        self.echoes = {"local": _Echoes(cfg.echo_s), "remote": _Echoes(cfg.echo_s)}

    def _remote_bus(self) -> Any:
        """The remote side's connection, not yet connected (``_connect_remote`` does it in the background: the
        other site may be down when we start)."""
        from ferhal.bus.client import Bus

        # a persistent session there (clean session 0, a fixed client id): the other site's broker keeps the
        # QoS 1/2 messages of our `in` topics while the link is down, and hands them over on the reconnect
        bus = Bus(parse_url(self.cfg.remote), client_id=f"ferhal-bridge-{self.cfg.name}", reconnect_min=0.5,
                  reconnect_max=self.cfg.reconnect_max, max_queued=self.cfg.queue, clean_session=False)
        bus._client.connect_timeout = 5.0
        return bus

    def _connect_remote(self) -> None:
        """Start connecting to the other site (after subscribing: its broker may hand over kept messages at once)."""
        self.remote._client.connect_async(self.remote.url.host, self.remote.url.port, keepalive=30)
        self.remote._client.loop_start()  # paho connects, and reconnects with backoff, on its own thread

    def start(self) -> Bridge:
        import ferhal.bus

        try:
            self.local = ferhal.bus.connect(self.local_url, client_id=f"ferhal-bridge-{self.cfg.name}-local",
                                            max_queued=self.cfg.queue)
        except ferhal.bus.BusError as exc:  # e.g. a users file and no anonymous clients: the bridge needs `local`
            raise ConfigError(f"[[bridge]] {self.cfg.name}: cannot connect to this broker ({exc}); "
                              "set local = \"mqtt://USER:PASSWORD@HOST:PORT\" for a user it accepts") from None
        try:
            self.remote = self._remote_bus()
            for t in self.cfg.topics:
                if t.direction in ("out", "both"):
                    self.local.subscribe(t.local_prefix + t.pattern, self._handler(t, "out"), qos=t.qos, raw=True,
                                         with_retain=True)
                if t.direction in ("in", "both"):
                    self.remote.subscribe(t.remote_prefix + t.pattern, self._handler(t, "in"), qos=t.qos,
                                          raw=True, with_retain=True)
            self._connect_remote()
        except BaseException:  # nothing half-started stays connected (the broker exits 2 on a config error)
            self.stop()
            raise
        log.info("bridge %s: %s <-> %s, %d topic(s)", self.cfg.name, self.local.url, self.remote.url,
                 len(self.cfg.topics))
        return self

    def _handler(self, t: BridgeTopic, direction: str) -> Any:
        src, dst = ("local", "remote") if direction == "out" else ("remote", "local")
        src_prefix, dst_prefix = (t.local_prefix, t.remote_prefix) if direction == "out" else (
            t.remote_prefix, t.local_prefix)

        def forward(topic: str, payload: bytes, retain: bool) -> None:
            fp = _fingerprint(topic, payload)
            if self.echoes[src].is_echo(fp):
                return  # our own copy, sent to that side a moment ago
            out_topic = dst_prefix + topic[len(src_prefix):]
            bus = self.remote if dst == "remote" else self.local
            self.echoes[dst].sent(_fingerprint(out_topic, payload))
            try:
                bus.publish(out_topic, payload, qos=t.qos, retain=retain)
            except Exception as exc:  # a full queue or a closed bus: counted in the log, never fatal
                log.warning("bridge %s: cannot forward %s: %s", self.cfg.name, out_topic, exc)
                return
            self.forwarded[direction] += 1

        return forward

    def stop(self) -> None:
        for bus in (self.remote, self.local):
            if bus is not None:
                try:
                    bus.close()
                except Exception as exc:
                    log.debug("bridge %s: close: %s", self.cfg.name, exc)


def start_bridges(bridges: list[BridgeConfig], address: tuple[str, int] | None) -> list[Bridge]:
    """The broker's hook: start ``bridges`` against this broker's plain listener at ``address`` (host, port)."""
    if not bridges:
        return []
    if address is None and any(not b.local for b in bridges):
        raise ConfigError("[[bridge]] needs the plain listener, or local = URL of this broker")
    out: list[Bridge] = []
    try:
        for cfg in bridges:
            host, port = address or ("127.0.0.1", 1883)
            host = "127.0.0.1" if host in ("0.0.0.0", "") else "::1" if host == "::" else host
            local = f"mqtt://[{host}]:{port}" if ":" in host else f"mqtt://{host}:{port}"
            out.append(Bridge(cfg, local).start())
    except BaseException:  # the bridges started before the one that failed are stopped again
        stop_bridges(out)
        raise
    return out


def stop_bridges(bridges: list[Bridge]) -> None:
    """Close every bridge's connections (before the broker stops, so they leave cleanly)."""
    for b in bridges:
        b.stop()
