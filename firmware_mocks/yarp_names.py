"""``ferhal-mock yarp-server``: a tiny YARP name server (the text protocol only; docs/YARP.md).

Enough for the tests and the demo to run without YARP installed: ``NAME_SERVER query``,
``register`` (``...`` lets it choose the host or port), ``unregister`` and ``list``, each answered
with ``registration ...`` lines and ``*** end of message``. Listens on loopback by default.
"""

from __future__ import annotations

import argparse
import logging
import signal
import socket
import sys
import threading

from .yarp_wire import WireError, recv_line

log = logging.getLogger(__name__)

END = "*** end of message\r\n"
MAX_PORTS = 10000


class YarpNameServer:
    """The name server: a registry of port name -> (host, port, carrier), served on TCP."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._listener = socket.create_server((host, port))
        self.host = host
        self.port = self._listener.getsockname()[1]
        self._lock = threading.Lock()
        self._next = self.port + 1
        self.registry: dict[str, tuple[str, int, str]] = {"/root": (host, self.port, "tcp")}
        self.requests: list[str] = []
        self._closed = False
        self._thread = threading.Thread(target=self._serve, name="yarp-names", daemon=True)

    def start(self) -> YarpNameServer:
        self._thread.start()
        return self

    def close(self) -> None:
        self._closed = True
        try:
            self._listener.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._listener.close()
        self._thread.join(timeout=5)

    def __enter__(self) -> YarpNameServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _serve(self) -> None:
        while not self._closed:
            try:
                conn, peer = self._listener.accept()
            except OSError:
                return
            threading.Thread(target=self._client, args=(conn, peer[0]), daemon=True).start()

    def _client(self, conn: socket.socket, peer: str) -> None:
        with conn:
            conn.settimeout(10)
            try:
                while True:
                    line = recv_line(conn, 4096)
                    if not line.strip():
                        continue
                    conn.sendall(self.answer(line, peer).encode())
            except (WireError, OSError):
                return

    def _line(self, name: str) -> str:
        host, port, carrier = self.registry[name]
        return f"registration name {name} ip {host} port {port} type {carrier}\r\n"

    def answer(self, line: str, peer: str = "127.0.0.1") -> str:
        """The reply to one request line (``NAME_SERVER query /p`` or just ``query /p``)."""
        words = line.split()
        if words and words[0] == "NAME_SERVER":
            words = words[1:]
        with self._lock:
            self.requests.append(" ".join(words))
            if len(words) == 2 and words[0] == "query":
                return (self._line(words[1]) if words[1] in self.registry else "") + END
            if len(words) >= 2 and words[0] == "register" and words[1].startswith("/"):
                carrier = words[2] if len(words) > 2 and words[2] != "..." else "tcp"
                host = words[3] if len(words) > 3 and words[3] != "..." else peer
                port_word = words[4] if len(words) > 4 else "..."
                if port_word in ("...", "-1", "0"):  # YARP's tools send -1 for "choose one"
                    port = self._next
                    self._next += 1
                else:
                    try:
                        port = int(port_word)
                    except ValueError:
                        return f"invalid port {port_word!r}\r\n{END}"
                if len(self.registry) >= MAX_PORTS and words[1] not in self.registry:
                    return f"too many ports\r\n{END}"
                self.registry[words[1]] = (host, port, carrier)
                log.info("registered %s at %s:%d (%s)", words[1], host, port, carrier)
                return self._line(words[1]) + END
            if len(words) == 2 and words[0] == "unregister":
                self.registry.pop(words[1], None)
                return f"registration name {words[1]} ip none port none type none\r\n{END}"
            if words[:1] == ["list"]:
                return "".join(self._line(n) for n in sorted(self.registry)) + END
        return f"unknown command {' '.join(words)[:80]!r}\r\n{END}"


def main(argv: list[str] | None = None) -> int:
    """Serve until SIGINT/SIGTERM; prints ``HOST PORT yarp`` (a yarp.conf line) on stdout."""
    parser = argparse.ArgumentParser(prog="ferhal-mock yarp-server", description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=10000, help="TCP port, 0 = any free one (default 10000)")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every registration")
    from ferhal.clihelp import finish  # --version and help defaults, as every ferhal command

    args = finish(parser).parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if not 0 <= args.port < 65536:
        print(f"ferhal-mock yarp-server: --port {args.port}: must be 0..65535", file=sys.stderr)
        return 2
    try:
        server = YarpNameServer(args.host, args.port).start()
    except OSError as exc:
        print(f"ferhal-mock yarp-server: cannot listen on {args.host}:{args.port}: {exc.strerror or exc}",
              file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"{server.host} {server.port} yarp", flush=True)
    try:
        while not stop.wait(1.0):
            pass
    finally:
        server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
