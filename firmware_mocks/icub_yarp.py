"""``ferhal-mock icub-yarp``: an iCub face as a YARP robot shows it: emotionInterface and the face raw port.

Written from docs/YARP.md alone (its wire code is :mod:`.yarp_wire`; it imports no driver and
no ``ferhal.yarp``): registers ``/icub/face/emotions/in`` (RPC, answering as emotionInterface's
``respond()`` does) and ``/icub/face/raw/in`` (one-string bottles written to the face line) with a
YARP name server, serves the tcp and text carriers, and draws the face like the serial mock.
``quit``, ``exit`` and ``bye`` stop it, as they stop the real module.
"""

from __future__ import annotations

import argparse
import logging
import re
import signal
import socket
import struct
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from importlib import resources
from pathlib import Path

from . import icub_face_draw as draw
from .yarp_wire import (
    ACK,
    Vocab,
    WireError,
    conf_server,
    name_request,
    pack,
    parse_text,
    read_message,
    recv_exact,
    recv_line,
    show_text,
    unpack,
)

log = logging.getLogger(__name__)

_COMMAND = re.compile(r"([LRMS])([0-9A-F]{2})")
PART_LETTER = {"leb": "L", "reb": "R", "mou": "M", "eli": "S"}
FAIL = [Vocab("fail"), "command not recognized"]
MAX_CONNECTIONS = 32


def emotion_table() -> dict[str, list[str]]:
    """The bundled emotions (name -> [L, R, M, S] codes, ``**`` = unchanged)."""
    text = resources.files(__package__).joinpath("icub_yarp.toml").read_text(encoding="utf-8")
    return dict(tomllib.loads(text)["emotions"])


def _word(item: object) -> str:
    return item if isinstance(item, str) else show_text([item])


class _Port:
    """One YARP port of the mock: a TCP listener whose connections are served by ``handle``."""

    def __init__(self, mock: IcubYarpMock, name: str, rpc: bool) -> None:
        self.mock, self.name, self.rpc = mock, name, rpc
        self.listener: socket.socket | None = None
        self.conns: set[socket.socket] = set()
        self.port = 0

    def open(self) -> None:
        self.listener = socket.create_server((self.mock.host, 0))
        self.port = self.listener.getsockname()[1]
        threading.Thread(target=self._accept, args=(self.listener,), name=f"mock {self.name}", daemon=True).start()
        name_request(self.mock.server, f"register {self.name} tcp {self.mock.host} {self.port}")

    def shut(self, unregister: bool = True) -> None:
        listener, self.listener = self.listener, None
        if listener is not None:
            try:
                listener.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            listener.close()
        for conn in list(self.conns):
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if unregister:
            try:
                name_request(self.mock.server, f"unregister {self.name}")
            except OSError:
                pass

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            if len(self.conns) >= MAX_CONNECTIONS:
                conn.close()
                continue
            self.conns.add(conn)
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            conn.settimeout(None)
            head = recv_exact(conn, 8)
            log.debug("%s: connection header %r", self.name, head)
            if head[:2] == b"YA" and head[6:] == b"RP":
                self._tcp(conn, struct.unpack("<i", head[2:6])[0] == 7777 + 131)
            elif head in (b"CONNECT ", b"CONNACK "):
                self._text(conn, head == b"CONNACK ")
            else:
                self.mock.errors += 1
        except (WireError, OSError, UnicodeDecodeError) as exc:
            log.debug("%s: connection ended: %s", self.name, exc)
        finally:
            self.conns.discard(conn)
            conn.close()

    def _tcp(self, conn: socket.socket, acks: bool) -> None:
        n = struct.unpack("<i", recv_exact(conn, 4))[0]
        if not 0 < n <= 1024:
            raise WireError(f"sender name of {n} bytes")
        log.debug("%s: sender %r, acks %s", self.name, recv_exact(conn, n), acks)
        conn.sendall(b"YA" + struct.pack("<H", self.port) + b"\0\0RP")
        while True:
            payload = read_message(conn)
            if len(payload) < 8 or payload[4:5] != b"~":
                self.mock.errors += 1
                raise WireError("message without a port command")
            kind, body = payload[5:6], payload[8:]
            if kind == b"\0":  # a text port command: "q" ends the connection
                if body[:1] == b"q":
                    return
                continue
            if kind not in (b"d", b"D"):
                self.mock.errors += 1
                continue
            try:
                bottle = unpack(body)
            except WireError:
                self.mock.errors += 1
                raise
            reply = self.mock.handle(self, bottle)
            if kind == b"d" and reply is not None:
                conn.sendall(self.mock.reply_bytes(pack(reply)))
            if acks:
                conn.sendall(ACK)
            if self.mock.quitting.is_set() and self.rpc:
                threading.Thread(target=self.mock.vanish, daemon=True).start()
                return

    def _text(self, conn: socket.socket, acks: bool) -> None:
        name = recv_line(conn, 1024).strip()
        conn.sendall(f"Welcome {name}\r\n".encode())
        while True:
            line = recv_line(conn).strip()
            if line == "q":
                return
            if line not in ("d", "D"):
                continue
            bottle = parse_text(recv_line(conn))
            reply = self.mock.handle(self, bottle)
            if line == "d" and reply is not None:
                conn.sendall((show_text(reply) + "\r\n").encode())
            if acks:
                conn.sendall(b"<ACK>\r\n")
            if self.mock.quitting.is_set() and self.rpc:
                threading.Thread(target=self.mock.vanish, daemon=True).start()
                return


class IcubYarpMock:
    """emotionInterface + the face raw port on loopback, registered with a YARP name server."""

    def __init__(self, server: tuple[str, int] | None = None, *, prefix: str = "/icub/face", emotions: bool = True,
                 raw: bool = True, host: str = "127.0.0.1",
                 on_change: Callable[[IcubYarpMock], None] | None = None) -> None:
        found = server or conf_server()
        if found is None:
            raise ValueError("no YARP name server: give --yarp-server HOST:PORT or write yarp.conf")
        self.server = found
        self.host = host
        self.on_change = on_change
        self.table = emotion_table()
        self.emotions_port = _Port(self, f"{prefix}/emotions/in", rpc=True) if emotions else None
        self.raw_port = _Port(self, f"{prefix}/raw/in", rpc=False) if raw else None
        self._lock = threading.Condition()
        #: the face: part letter -> code (None until set)
        self.face: dict[str, int | None] = {"L": None, "R": None, "M": None, "S": None}
        #: every RPC command received, in YARP's text form
        self.rpc_log: list[str] = []
        #: every string written to the face line: ("emotions" | "raw", text)
        self.line_log: list[tuple[str, str]] = []
        self.errors = 0
        #: test switches: "hang" never answers RPCs, "garbage" answers with bytes that are no bottle
        self.misbehave: str | None = None
        self.quitting = threading.Event()

    # -- lifecycle ------------------------------------------------------------------------------

    def ports(self) -> list[_Port]:
        return [p for p in (self.emotions_port, self.raw_port) if p is not None]

    def start(self) -> IcubYarpMock:
        for p in self.ports():
            p.open()
        return self

    def vanish(self, unregister: bool = True) -> None:
        """Close every port and connection (the module died); unregister unless told not to."""
        for p in self.ports():
            p.shut(unregister)

    def restart(self) -> None:
        """Open the ports again on fresh TCP ports (a restarted module) and re-register them."""
        self.vanish(unregister=False)
        self.quitting.clear()
        for p in self.ports():
            p.open()

    def close(self) -> None:
        self.vanish()

    def __enter__(self) -> IcubYarpMock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what a test reads ------------------------------------------------------------------------

    def raw_strings(self, source: str | None = None) -> list[str]:
        with self._lock:
            return [t for s, t in self.line_log if source is None or s == source]

    def wait_for(self, predicate: Callable[[IcubYarpMock], bool], timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        with self._lock:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(min(left, 0.1))
            return True

    def render_text(self) -> str:
        f = self.face
        return draw.render_text(f["L"] or 0, f["R"] or 0, f["M"] or 0, f["S"])

    def write_png(self, path: str | Path) -> None:
        f = self.face
        draw.write_png(path, draw.render(f["L"] or 0, f["R"] or 0, f["M"] or 0, f["S"]))

    # -- behaviour ------------------------------------------------------------------------------

    def reply_bytes(self, bottle: bytes) -> bytes:
        if self.misbehave == "garbage":
            return b"\x07\x00\x00\x00\xff\xff\xff\x7f" + b"junk" * 4
        return bottle

    def handle(self, port: _Port, bottle: list) -> list | None:
        if port.rpc:
            if self.misbehave == "hang":
                time.sleep(3600)
            return self.respond(bottle)
        if bottle and isinstance(bottle[0], str):
            self._line("raw", bottle[0])
        else:
            self.errors += 1
        return None

    def _line(self, source: str, text: str) -> None:
        changed = False
        with self._lock:
            self.line_log.append((source, text))
            for m in _COMMAND.finditer(text):
                self.face[m.group(1)] = int(m.group(2), 16)
                changed = True
            self._lock.notify_all()
        if changed and self.on_change is not None:
            try:
                self.on_change(self)
            except Exception:  # a display hook must not stop the port
                log.exception("on_change hook failed")

    def _emit(self, part: str, name: str) -> bool:
        """One part from the emotion table (emotionInterface's setLeftEyebrow & co.): False if unknown."""
        row = next((codes for key, codes in self.table.items() if key == name[:3]), None)
        if row is None:
            return False
        code = row["LRMS".index(part)]
        if code != "**":
            self._line("emotions", part + code)
            time.sleep(0.001)
        return True

    def respond(self, bottle: list) -> list:
        """emotionInterface's answer to one command (docs/YARP.md, "emotionInterface")."""
        with self._lock:
            self.rpc_log.append(show_text(bottle))
            self._lock.notify_all()
        words = [_word(x) for x in bottle]
        head = words[0] if words else ""
        if head in ("quit", "exit", "bye"):
            self.quitting.set()  # the port closes once this reply is out (see _Port)
            return [Vocab("fail"), Vocab("bye")]
        if head == "help":
            return [Vocab("many"), " commands are: \nhelp         to display this message\n"]
        if head != "set" or len(words) < 3:
            return list(FAIL)
        what, arg = words[1], words[2]
        if what == "all":
            for part in "LRMS":
                self._emit(part, arg)
            return [Vocab("ok")]
        if what in PART_LETTER:
            return [Vocab("ok")] if self._emit(PART_LETTER[what], arg) else list(FAIL)
        if what == "raw":
            self._line("emotions", arg)
            return [Vocab("ok")]
        if what == "brig":
            self._line("emotions", "B0" + arg[:1])
            return [Vocab("ok")]
        return list(FAIL)  # get, col and mask (no RFE board here), anything else


def _server_arg(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = 0
    if not host or not 0 < number < 65536:
        raise argparse.ArgumentTypeError(f"{text!r}: expected HOST:PORT")
    return host, number


def main(argv: list[str] | None = None) -> int:
    """Run until SIGINT/SIGTERM or a ``quit`` RPC; prints each port's name and address on stdout."""
    parser = argparse.ArgumentParser(prog="ferhal-mock icub-yarp", description=__doc__.splitlines()[0])
    parser.add_argument("--yarp-server", type=_server_arg, metavar="HOST:PORT",
                        help="the YARP name server (default: the one in yarp.conf)")
    parser.add_argument("--prefix", default="/icub/face",
                        help="port name prefix; /icubSim/face for the simulator's names (default /icub/face)")
    parser.add_argument("--no-emotions", action="store_true", help="no emotionInterface port (default: both ports)")
    parser.add_argument("--no-raw", action="store_true", help="no face raw port (default: both ports)")
    parser.add_argument("--png-dir", type=Path, help="write face.png here after every change (default: none)")
    parser.add_argument("--text", action="store_true", help="print the face as text after every change")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every connection")
    from ferhal.clihelp import finish  # --version and help defaults, as every ferhal command

    args = finish(parser).parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")

    def on_change(mock: IcubYarpMock) -> None:
        if args.png_dir is not None:
            mock.write_png(args.png_dir / "face.png")
        if args.text:
            print(mock.render_text(), flush=True)

    try:
        if args.png_dir is not None:
            args.png_dir.mkdir(parents=True, exist_ok=True)
        mock = IcubYarpMock(args.yarp_server, prefix=args.prefix, emotions=not args.no_emotions,
                            raw=not args.no_raw, on_change=on_change).start()
    except ValueError as exc:
        print(f"ferhal-mock icub-yarp: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"ferhal-mock icub-yarp: cannot start (name server unreachable?): {exc.strerror or exc}",
              file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    for p in mock.ports():
        print(f"{p.name} {mock.host}:{p.port}", flush=True)
    try:
        while not stop.wait(0.2):
            if mock.quitting.is_set():
                print("quit received: emotionInterface stopped", flush=True)
                break
    finally:
        mock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
