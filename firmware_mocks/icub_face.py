"""``ferhal-mock icub-face``: an iCub classic face board on a pseudo-terminal (docs/HARDWARE.md §2).

Written from docs/HARDWARE.md alone (it imports no driver code), so a driver tested against it can
fail for real. The board reads fixed 3-byte commands (``L``/``R``/``M``/``S`` + two uppercase
hex digits, no terminator), resynchronises on garbage, and sends nothing back. A pty cannot
carry 7E1 (Linux forces 8N1 on ptys) but keeps the speed the host set, so the mock checks the
speed and treats input at any other speed as garbled, as a real board would see it.
"""

from __future__ import annotations

import argparse
import collections
import errno
import logging
import os
import re
import select
import signal
import sys
import termios
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from . import icub_face_draw as draw

log = logging.getLogger(__name__)

PARTS = b"LRMS"
_HEX = frozenset(b"0123456789ABCDEF")
_SPEEDS = {getattr(termios, n): int(n[1:]) for n in dir(termios) if re.fullmatch(r"B\d+", n)}


@dataclass(frozen=True)
class BoardState:
    """What the board shows: each eyebrow's and the mouth's LED bits, and the eyelid servo position."""

    left: int = 0
    right: int = 0
    mouth: int = 0
    eyelids: int | None = None  # unknown until the first S command

    @property
    def codes(self) -> dict[str, int | None]:
        """``{"L": .., "R": .., "M": .., "S": ..}``."""
        return {"L": self.left, "R": self.right, "M": self.mouth, "S": self.eyelids}


@dataclass(frozen=True)
class LogEntry:
    """One thing the board saw: a command (``"M0B"``), or garbage / garbled bytes with a note."""

    time: float  # time.time()
    perf: float  # time.perf_counter() when the chunk was read
    command: str | None
    raw: bytes
    note: str = ""


class CommandParser:
    """Byte stream -> (part, code) commands; a byte that cannot start a valid command is dropped."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.garbage = 0

    def reset(self) -> None:
        """Forget a partial command."""
        self._buf.clear()

    def feed(self, data: bytes) -> tuple[list[tuple[str, int]], bytes]:
        """Parse ``data``; return the complete commands and the bytes dropped as garbage."""
        self._buf += data
        out: list[tuple[str, int]] = []
        dropped = bytearray()
        buf = self._buf
        while buf:
            if buf[0] not in PARTS:
                dropped.append(buf.pop(0))
                continue
            if len(buf) < 3:
                if len(buf) == 2 and buf[1] not in _HEX:
                    dropped.append(buf.pop(0))
                    continue
                break
            if buf[1] in _HEX and buf[2] in _HEX:
                out.append((chr(buf[0]), int(buf[1:3].decode("ascii"), 16)))
                del buf[:3]
            else:
                dropped.append(buf.pop(0))  # resynchronise one byte later
        self.garbage += len(dropped)
        return out, bytes(dropped)


class IcubFaceMock:
    """The board on a pty: ``path`` is the slave the driver opens; state, log and errors are a test API."""

    def __init__(
        self,
        baud: int = 9600,
        link: str | Path | None = None,
        on_change: Callable[[IcubFaceMock], None] | None = None,
        log_size: int = 10000,
    ) -> None:
        if baud not in _SPEEDS.values():
            raise ValueError(f"baud = {baud!r}: not a standard termios speed")
        self.baud = baud
        self.link = Path(link) if link is not None else None
        self.on_change = on_change
        self._cond = threading.Condition()
        self._state = BoardState()
        self.log: collections.deque[LogEntry] = collections.deque(maxlen=log_size)
        self.errors: collections.Counter[str] = collections.Counter()
        self.bytes_received = 0
        self.last_byte_perf = 0.0
        self.generation = 0  # +1 each time the pty is (re)created
        self.line_resets = 0  # +1 each time the line is set back to fresh after a host closed it
        self._parser = CommandParser()
        self._master = -1
        self._fresh: list | None = None
        self._host_open = False
        self.path: str | None = None
        self._thread: threading.Thread | None = None
        self._wake_r, self._wake_w = os.pipe()
        self._stop = False

    # -- lifecycle -----------------------------------------------------------------------------

    def start(self) -> IcubFaceMock:
        """Create the pty (and the link) and start reading."""
        self.plug(reset=True)
        return self

    def plug(self, reset: bool = True) -> str:
        """Create a fresh pty (a new device node), point the link at it, start reading; returns its path."""
        if self._master >= 0:
            raise RuntimeError("the mock device is already plugged in")
        master, slave = os.openpty()
        os.set_blocking(master, False)
        path = os.ttyname(slave)
        # the line settings a fresh port has; restored whenever the host lets go, so the next
        # host's configuration is always a change (Linux refuses a tcsetattr on a pty that
        # changes nothing it can apply, which a 7E1 request on a pty left at 8N1 9600 is)
        self._fresh = termios.tcgetattr(slave)
        os.close(slave)  # the host opens the slave; termios is read and reset through the master
        with self._cond:
            self._master, self.path = master, path
            self._host_open = False
            self._parser.reset()
            self.generation += 1
            if reset:
                self._state = BoardState()  # a board that was powered off shows nothing
            self._cond.notify_all()
        if self.link is not None:
            tmp = self.link.with_name(f".{self.link.name}.tmp")
            tmp.unlink(missing_ok=True)
            os.symlink(path, tmp)
            os.replace(tmp, self.link)
        self._stop = False
        self._thread = threading.Thread(target=self._read_loop, name=f"icub-face-mock {path}", daemon=True)
        self._thread.start()
        log.info("icub face board on %s", path)
        return path

    def unplug(self) -> None:
        """Take the device away: stop reading, close the pty (the host's port hangs up), remove the link."""
        if self._master < 0:
            return
        self.stall()
        if self.link is not None and self.link.is_symlink():
            self.link.unlink(missing_ok=True)
        with self._cond:
            if self._master >= 0:
                os.close(self._master)
            self._master = -1
            self.path = None
            self._host_open = False
            self._cond.notify_all()

    def stall(self) -> None:
        """Stop reading (a hung board): the host's writes pile up in the pty until they block."""
        thread = self._thread
        if thread is None:
            return
        self._stop = True
        os.write(self._wake_w, b"x")
        thread.join(timeout=5)
        self._thread = None

    def resume(self) -> None:
        """Read again after :meth:`stall`."""
        if self._thread is not None or self._master < 0:
            return
        self._stop = False
        self._thread = threading.Thread(target=self._read_loop, name=f"icub-face-mock {self.path}", daemon=True)
        self._thread.start()

    def recreate(self, reset: bool = True) -> str:
        """Unplug and plug again (the device node's name changes; the link follows)."""
        self.unplug()
        return self.plug(reset=reset)

    def close(self) -> None:
        """Unplug and release everything; idempotent."""
        self.unplug()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> IcubFaceMock:
        return self.start() if self._master < 0 else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the test API --------------------------------------------------------------------------

    @property
    def state(self) -> BoardState:
        """The face the board shows now."""
        with self._cond:
            return self._state

    @property
    def commands(self) -> list[str]:
        """Every valid command received, in order (``["L02", "R02", ...]``)."""
        with self._cond:
            return [e.command for e in self.log if e.command is not None]

    def clear_log(self) -> None:
        """Forget the log and error counts (the face stays)."""
        with self._cond:
            self.log.clear()
            self.errors.clear()

    def line_speed(self) -> int | None:
        """The speed the host set on the tty (termios on the pty), or None when unplugged."""
        with self._cond:
            fd = self._master
            if fd < 0:
                return None
            attrs = termios.tcgetattr(fd)  # on Linux the master reports the slave's settings
        return _SPEEDS.get(attrs[5], attrs[5])

    @property
    def host_open(self) -> bool:
        """Whether a host had the port open when the reader last looked (within about 0.5 s)."""
        with self._cond:
            return self._host_open

    def wait_for(self, predicate: Callable[[IcubFaceMock], bool], timeout: float = 10.0) -> bool:
        """Block until ``predicate(mock)`` holds (re-checked on every received chunk), up to ``timeout`` s."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(timeout=min(left, 0.1))
            return True

    def render(self):  # type: ignore[no-untyped-def]
        """The face as a BGR image (numpy array)."""
        s = self.state
        return draw.render(s.left, s.right, s.mouth, s.eyelids)

    def render_text(self) -> str:
        """The face as ASCII art."""
        s = self.state
        return draw.render_text(s.left, s.right, s.mouth, s.eyelids)

    def write_png(self, path: str | Path) -> None:
        """Draw the face into ``path``."""
        draw.write_png(path, self.render())

    # -- the board -----------------------------------------------------------------------------

    def _read_loop(self) -> None:
        master = self._master
        while not self._stop:
            try:
                ready, _, _ = select.select([master, self._wake_r], [], [], 0.5)
            except (OSError, ValueError):
                return
            if self._wake_r in ready:
                os.read(self._wake_r, 64)
            if not ready:  # the master would report EIO (readable) if no host had the port open
                with self._cond:
                    self._host_open = True
            if master not in ready:
                continue
            try:
                data = os.read(master, 4096)
            except BlockingIOError:
                continue
            except OSError as exc:
                if exc.errno != errno.EIO:
                    log.error("pty read failed: %s", exc)
                    return
                # EIO: no host has the port open; reset the line and wait for one
                self._host_gone(master)
                select.select([self._wake_r], [], [], 0.05)
                continue
            if data:
                with self._cond:
                    self._host_open = True
                self._ingest(data, time.perf_counter())

    def _host_gone(self, master: int) -> None:
        with self._cond:
            if not self._host_open:
                return
            self._host_open = False
            self._parser.reset()
        try:
            data = os.read(master, 4096)  # still no host? (a new one may have opened meanwhile)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if data:
            with self._cond:
                self._host_open = True
            self._ingest(data, time.perf_counter())
            return
        assert self._fresh is not None  # set by plug(), before the reader starts
        try:
            termios.tcsetattr(master, termios.TCSANOW, self._fresh)
        except termios.error as exc:
            log.debug("cannot reset the line settings: %s", exc)
            return
        with self._cond:
            self.line_resets += 1
            self._cond.notify_all()

    def _mark_line(self, master: int) -> None:
        """Set IGNBRK on the line once the host has configured it (it has written to us).

        Linux refuses a tcsetattr on a pty that changes nothing it can apply, and a 7E1 request
        on a pty already at 9600 raw is exactly that (data bits and parity are forced to 8N1);
        so a host reopening the port would fail. IGNBRK (ignore a BREAK on the host's input,
        which never carries one here) is cleared by every raw-mode host, so its next open is
        always a change. Only done after data arrived, so it never races the host's own setup.
        """
        try:
            attrs = termios.tcgetattr(master)
            if not attrs[0] & termios.IGNBRK:
                attrs[0] |= termios.IGNBRK
                termios.tcsetattr(master, termios.TCSANOW, attrs)
        except termios.error as exc:
            log.debug("cannot mark the line settings: %s", exc)

    def _ingest(self, data: bytes, perf: float) -> None:
        speed = self.line_speed()
        with self._cond:
            master = self._master
        if master >= 0:
            self._mark_line(master)
        now = time.time()
        changed = False
        with self._cond:
            self.bytes_received += len(data)
            self.last_byte_perf = perf
            if speed != self.baud:
                # at the wrong speed a UART sees framing errors and junk, never the host's bytes
                self.errors["garbled"] += len(data)
                self._parser.reset()
                self.log.append(LogEntry(now, perf, None, data, f"garbled: host sends at {speed} baud, "
                                                                f"board listens at {self.baud}"))
            else:
                commands, dropped = self._parser.feed(data)
                if dropped:
                    self.errors["garbage"] += len(dropped)
                    self.log.append(LogEntry(now, perf, None, dropped, "garbage: not a command, skipped"))
                for part, code in commands:
                    self._apply(part, code)
                    self.log.append(LogEntry(now, perf, f"{part}{code:02X}", f"{part}{code:02X}".encode()))
                    changed = True
            self._cond.notify_all()
        if changed and self.on_change is not None:
            try:
                self.on_change(self)
            except Exception:  # a display hook must not kill the board
                log.exception("on_change hook failed")

    def _apply(self, part: str, code: int) -> None:
        s = self._state
        if part == "L":
            self._state = BoardState(code, s.right, s.mouth, s.eyelids)
        elif part == "R":
            self._state = BoardState(s.left, code, s.mouth, s.eyelids)
        elif part == "M":
            self._state = BoardState(s.left, s.right, code, s.eyelids)
        else:
            self._state = BoardState(s.left, s.right, s.mouth, code)


def main(argv: list[str] | None = None) -> int:
    """Run the mock board until SIGINT/SIGTERM; prints the pty path (and the link) on stdout."""
    parser = argparse.ArgumentParser(prog="ferhal-mock icub-face", description=__doc__.splitlines()[0])
    parser.add_argument("--png-dir", type=Path, help="write face.png here after every change")
    parser.add_argument("--baud", type=int, default=9600, help="the speed the board listens at (9600)")
    parser.add_argument("--link", type=Path, help="keep a symlink here to the current pty (/tmp/x/ttyICUB)")
    parser.add_argument("--text", action="store_true", help="print the face as text after every change")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    parser.add_argument("-q", "--quiet", action="store_true")
    from ferhal.clihelp import finish  # --version and help defaults, as every ferhal command

    args = finish(parser).parse_args(argv)
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        stream=sys.stderr)

    def on_change(mock: IcubFaceMock) -> None:
        if args.png_dir is not None:
            mock.write_png(args.png_dir / "face.png")
        if args.text:
            print(mock.render_text(), flush=True)

    try:
        if args.png_dir is not None:
            args.png_dir.mkdir(parents=True, exist_ok=True)
        mock = IcubFaceMock(baud=args.baud, link=args.link, on_change=on_change)
        mock.start()
        if args.png_dir is not None:
            mock.write_png(args.png_dir / "face.png")
    except (OSError, ValueError) as exc:
        print(f"ferhal-mock icub-face: cannot start: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(mock.path, flush=True)
    if args.link is not None:
        print(f"link {args.link} -> {mock.path}", flush=True)
    try:
        while not stop.wait(1.0):
            pass
    finally:
        mock.close()
        total = sum(v for k, v in mock.errors.items() if k != "commands")
        log.info("stopped after %d bytes, %d commands, %d bad bytes", mock.bytes_received,
                 len(mock.commands), total)
    return 0


if __name__ == "__main__":
    sys.exit(main())
