"""The YARP name server's text protocol: ``NAME_SERVER query|register|unregister /port`` over TCP.

Each request opens a connection, sends one line and reads reply lines up to ``*** end of message``
(docs/YARP.md, "Name server"). Replies are bounded in size and time.
"""

from __future__ import annotations

import re
import socket
from dataclasses import dataclass

from ferhal.errors import ConfigError, DriverError

from .conf import NameServer

MAX_REPLY_BYTES = 64 * 1024
END = "*** end of message"

_PORT_NAME = re.compile(r"/[\x21-\x7e]{0,255}")
_REGISTRATION = re.compile(r"registration name (\S+) ip (\S+) port (\d+) type (\S+)")


class NameServerError(DriverError):
    """The name server is unreachable or answered something that is not its protocol."""


@dataclass(frozen=True)
class Contact:
    """Where a port listens: its name, host, TCP port and carrier."""

    name: str
    host: str
    port: int
    carrier: str = "tcp"


def check_port_name(name: str, where: str = "port") -> str:
    """A YARP port name: ``/`` then 1..255 printable characters, no spaces."""
    if not isinstance(name, str) or not _PORT_NAME.fullmatch(name) or name == "/":
        raise ConfigError(f"{where} = {name!r}: a YARP port name starts with '/' and has no spaces, "
                          "e.g. /icub/face/emotions/in")
    return name


def request(server: NameServer, line: str, timeout: float = 5.0) -> list[str]:
    """Send one ``NAME_SERVER`` line; the reply's lines before the end marker."""
    try:
        with socket.create_connection((server.host, server.port), timeout=timeout) as sock:
            sock.settimeout(timeout)
            sock.sendall(f"NAME_SERVER {line}\n".encode("ascii"))
            data = b""
            while END.encode() not in data:
                chunk = sock.recv(4096)
                if not chunk:
                    break
                data += chunk
                if len(data) > MAX_REPLY_BYTES:
                    raise NameServerError(f"YARP name server {server}: reply longer than {MAX_REPLY_BYTES} bytes")
    except TimeoutError:
        raise NameServerError(f"YARP name server {server}: no reply to {line.split()[0]} within {timeout:g} s") \
            from None
    except OSError as exc:
        raise NameServerError(
            f"YARP name server {server} unreachable ({exc.strerror or exc}); is yarpserver running?"
        ) from exc
    text = data.decode("utf-8", "replace")
    if END not in text:
        raise NameServerError(f"YARP name server {server}: reply to {line.split()[0]} ended without {END!r}")
    lines = [ln.strip() for ln in text.split(END, 1)[0].splitlines()]
    return [ln for ln in lines if ln]


def _contact(lines: list[str], server: NameServer) -> Contact | None:
    for ln in lines:
        m = _REGISTRATION.fullmatch(ln)
        if m:
            port = int(m.group(3))
            if not 0 < port < 65536:
                raise NameServerError(f"YARP name server {server}: registration with port {port}")
            return Contact(m.group(1), m.group(2), port, m.group(4))
    return None


def query(server: NameServer, name: str, timeout: float = 5.0) -> Contact | None:
    """Where ``name`` listens, or None when the server does not know it."""
    check_port_name(name)
    contact = _contact(request(server, f"query {name}", timeout), server)
    if contact is not None and contact.port == 0:
        return None
    return contact


def register(server: NameServer, name: str, host: str = "...", port: int | None = None, carrier: str = "tcp",
             timeout: float = 5.0) -> Contact:
    """Register ``name`` at host:port (``...`` lets the server choose); the registration it made."""
    check_port_name(name)
    lines = request(server, f"register {name} {carrier} {host} {port if port is not None else '...'}", timeout)
    contact = _contact(lines, server)
    if contact is None:
        raise NameServerError(f"YARP name server {server} refused to register {name}: {' / '.join(lines)[:200]}")
    return contact


def unregister(server: NameServer, name: str, timeout: float = 5.0) -> None:
    """Remove ``name``'s registration."""
    check_port_name(name)
    request(server, f"unregister {name}", timeout)


__all__ = ["Contact", "NameServerError", "check_port_name", "query", "register", "request", "unregister"]
