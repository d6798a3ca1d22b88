"""Broker URLs (``mqtt://``, ``mqtts://``, ``user:password@``): parsed into a plain value, no I/O."""

from __future__ import annotations

from dataclasses import dataclass, field
from urllib.parse import parse_qs, unquote, urlsplit

from ferhal.errors import ConfigError

DEFAULT_URL = "mqtt://127.0.0.1:1883"
DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}
#: query keys a URL may carry (``mqtts://host?ca=/etc/ssl/lab-ca.pem``)
QUERY_KEYS = ("ca",)


@dataclass(frozen=True, kw_only=True)
class BrokerURL:
    """Where the broker is and how to reach it; ``str()`` gives the URL back without the password."""

    scheme: str
    host: str
    port: int
    username: str | None = None
    password: str | None = field(default=None, repr=False)  # never in logs or tracebacks
    ca_file: str | None = None

    @property
    def tls(self) -> bool:
        """Whether the connection is TLS (``mqtts://``)."""
        return self.scheme == "mqtts"

    def __str__(self) -> str:
        user = f"{self.username}@" if self.username is not None else ""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{user}{host}:{self.port}"


def parse_url(url: str) -> BrokerURL:
    """Parse a broker URL; a ConfigError names the part that is wrong and what is allowed."""
    shown = _redacted(url)  # errors quote the URL as given, minus any password
    if not isinstance(url, str) or not url.strip():
        raise ConfigError(f"broker URL {shown!r} is empty: expected mqtt://host:port or mqtts://host:port")
    text = url.strip()
    if "://" not in text:
        raise ConfigError(f"broker URL {shown!r} has no scheme: expected mqtt://host:port or mqtts://host:port")
    parts = urlsplit(text)
    scheme = parts.scheme.lower()
    if scheme not in DEFAULT_PORTS:
        raise ConfigError(f"broker URL {shown!r}: scheme {parts.scheme!r} is not supported, use mqtt or mqtts")
    if parts.path not in ("", "/"):
        raise ConfigError(f"broker URL {shown!r}: path {parts.path!r} is not allowed, a broker URL has none")
    if parts.fragment:
        raise ConfigError(f"broker URL {shown!r}: fragment {parts.fragment!r} is not allowed")
    host = parts.hostname
    if not host:
        raise ConfigError(f"broker URL {shown!r} has no host: expected {scheme}://host:port")
    try:
        port = parts.port
    except ValueError:
        raise ConfigError(f"broker URL {shown!r}: the port must be an integer 1..65535") from None
    if port is None:
        if parts.netloc.endswith(":"):
            raise ConfigError(f"broker URL {shown!r}: the port after ':' is empty")
        port = DEFAULT_PORTS[scheme]
    elif not 1 <= port <= 65535:
        raise ConfigError(f"broker URL {shown!r}: port {port} is out of range 1..65535")
    username = unquote(parts.username) if parts.username is not None else None
    password = unquote(parts.password) if parts.password is not None else None
    if username == "" and password is not None:
        raise ConfigError(f"broker URL {shown!r}: a password needs a user name (user:password@host)")
    ca_file = None
    if parts.query:
        query = parse_qs(parts.query, keep_blank_values=True, strict_parsing=False)
        for key, values in query.items():
            if key not in QUERY_KEYS:
                raise ConfigError(f"broker URL {shown!r}: query key {key!r} is unknown, known keys: ca")
            if len(values) != 1 or not values[0]:
                raise ConfigError(f"broker URL {shown!r}: query key {key!r} needs exactly one non-empty value")
        if "ca" in query:
            if scheme != "mqtts":
                raise ConfigError(f"broker URL {shown!r}: ?ca= is only meaningful with mqtts://")
            ca_file = query["ca"][0]
    return BrokerURL(
        scheme=scheme, host=host, port=port, username=username or None, password=password, ca_file=ca_file
    )


def _redacted(url: object) -> object:
    """``url`` with the password of its ``user:password@`` part replaced by ``***`` (for messages)."""
    if not isinstance(url, str) or "://" not in url:
        return url
    scheme, rest = url.split("://", 1)
    netloc, sep, tail = rest.partition("/")
    netloc, qsep, query = netloc.partition("?")
    if "@" not in netloc:
        return url
    userinfo, host = netloc.rsplit("@", 1)
    if ":" in userinfo:
        userinfo = userinfo.split(":", 1)[0] + ":***"
    return f"{scheme}://{userinfo}@{host}{qsep}{query}{sep}{tail}"
