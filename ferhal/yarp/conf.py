"""Where the YARP name server is: ``yarp.conf`` found by YARP's own rules (docs/YARP.md, "Name server").

``$YARP_CONFIG_HOME``, else ``$XDG_CONFIG_HOME/yarp``, else ``~/.config/yarp``; the file is
``yarp.conf``, or ``_x.conf`` for the namespace ``/x`` (``$YARP_NAMESPACE`` or the first word of
``yarp_namespace.conf`` in the same folder). Its first line is ``HOST PORT [yarp]``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from ferhal.errors import ConfigError

MAX_CONF_BYTES = 64 * 1024
DEFAULT_PORT = 10000


@dataclass(frozen=True)
class NameServer:
    """A YARP name server's address."""

    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.host}:{self.port}"


def config_home(env: Mapping[str, str] | None = None) -> Path:
    """YARP's configuration folder for this user."""
    env = os.environ if env is None else env
    if env.get("YARP_CONFIG_HOME"):
        return Path(env["YARP_CONFIG_HOME"])
    if env.get("XDG_CONFIG_HOME"):
        return Path(env["XDG_CONFIG_HOME"]) / "yarp"
    home = env.get("HOME") or str(Path.home())
    return Path(home) / ".config" / "yarp"


def _read_small(path: Path) -> str:
    with open(path, "rb") as f:
        data = f.read(MAX_CONF_BYTES + 1)
    if len(data) > MAX_CONF_BYTES:
        raise ConfigError(f"{path}: larger than {MAX_CONF_BYTES} bytes; a YARP conf file is one line")
    return data.decode("utf-8", "replace")


def namespace(env: Mapping[str, str] | None = None) -> str:
    """The YARP namespace in use (``/root`` when none is set)."""
    env = os.environ if env is None else env
    if env.get("YARP_NAMESPACE"):
        return env["YARP_NAMESPACE"].split()[0]
    path = config_home(env) / "yarp_namespace.conf"
    try:
        words = _read_small(path).split()
    except FileNotFoundError:
        return "/root"
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror or exc}") from exc
    return words[0] if words else "/root"


def conf_path(env: Mapping[str, str] | None = None) -> Path:
    """The conf file naming the server: ``yarp.conf``, or ``_x.conf`` for namespace ``/x``."""
    ns = namespace(env)
    name = "yarp.conf" if ns == "/root" else ns.replace("/", "_") + ".conf"
    return config_home(env) / name


def parse_server(text: str, where: str = "--yarp-server") -> NameServer:
    """``HOST:PORT`` (or ``HOST PORT``) as a NameServer; ConfigError otherwise."""
    host, sep, port = text.strip().rpartition(":") if ":" in text else text.strip().partition(" ")
    host = host.strip().strip("[]")
    try:
        number = int(port.split()[0]) if port.strip() else -1
    except ValueError:
        number = -1
    if not sep or not host or not 0 < number < 65536:
        raise ConfigError(f"{where} = {text!r}: expected HOST:PORT, e.g. 127.0.0.1:10000")
    return NameServer(host, number)


def find_server(env: Mapping[str, str] | None = None) -> NameServer:
    """The name server from the user's YARP conf file; ConfigError saying how to set it when absent."""
    path = conf_path(env)
    try:
        text = _read_small(path)
    except FileNotFoundError:
        raise ConfigError(
            f"no YARP name server configured: {path} does not exist; run `yarp conf HOST PORT` "
            "or pass --yarp-server HOST:PORT"
        ) from None
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror or exc}") from exc
    words = text.split()
    if len(words) < 2:
        raise ConfigError(f"{path}: expected 'HOST PORT yarp' on its first line, got {text.strip()[:60]!r}")
    return parse_server(f"{words[0]}:{words[1]}", where=str(path))


__all__ = ["NameServer", "conf_path", "config_home", "find_server", "namespace", "parse_server"]
