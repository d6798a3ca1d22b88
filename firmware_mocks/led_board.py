"""``ferhal-mock led-board``: a protocol-v1 LED board on a pseudo-terminal or a (virtual) CAN bus.

The board shows one colour per expression category (``led_board.toml``) and reports what it
shows in a status message: on start, on each change, and every ``--heartbeat`` seconds. It counts
the frames it cannot use; the first bad frame of a run turns its state to fault (a status at once),
the next expression back to online. The firmware in ``firmware/led_board`` behaves the same.
Written from docs/PROTOCOL.md alone, like firmware would be: its CBOR, COBS
and CRC code is its own (a small subset), and it imports nothing of ``ferhal.protocol``, so a
test of a host link against it can fail for real.
"""

from __future__ import annotations

import argparse
import logging
import os
import select
import signal
import sys
import threading
import time
import tomllib
from collections import Counter
from dataclasses import dataclass, field
from importlib.resources import files
from typing import Any

log = logging.getLogger("ferhal.mock.led_board")

KIND_EXPRESSION, KIND_FRAME, KIND_STATUS = 1, 2, 3
OFFLINE, ONLINE, FAULT = 0, 1, 2
MAX_MESSAGE = 4096


class BadMessage(ValueError):
    """A frame or message the board cannot use; ``reason`` (the counter's key) holds no input values."""

    def __init__(self, text: str, reason: str | None = None) -> None:
        super().__init__(text)
        self.reason = reason or text


# ------------------------------------------------------------------ the board's own wire code


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE, bit by bit (a board without a table)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def cobs_stuff(data: bytes) -> bytes:
    """COBS-encode ``data`` (no 0x00 in the result)."""
    out = bytearray([0])
    code_at, code = 0, 1
    for b in data:
        if b == 0:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
            continue
        out.append(b)
        code += 1
        if code == 0xFF:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
    out[code_at] = code
    return bytes(out)


def cobs_unstuff(data: bytes) -> bytes:
    """Undo COBS; BadMessage if a group runs past the end."""
    out = bytearray()
    i = 0
    while i < len(data):
        code = data[i]
        if code == 0 or i + code > len(data):
            raise BadMessage(f"COBS group at {i} runs past the frame", "COBS group runs past the frame")
        out += data[i + 1 : i + code]
        i += code
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def to_frame(message: bytes) -> bytes:
    """COBS(message CRC16) 0x00."""
    c = crc16(message)
    return cobs_stuff(message + bytes([c >> 8, c & 0xFF])) + b"\x00"


def from_frame(content: bytes) -> bytes:
    """The message inside one frame's content (between delimiters)."""
    raw = cobs_unstuff(content)
    if len(raw) < 3:
        raise BadMessage("frame too short")
    if crc16(raw[:-2]) != (raw[-2] << 8) | raw[-1]:
        raise BadMessage("CRC mismatch")
    return raw[:-2]


def _head(major: int, n: int) -> bytes:
    if n < 24:
        return bytes([major << 5 | n])
    for ai, width in ((24, 1), (25, 2), (26, 4), (27, 8)):
        if n < 1 << (8 * width):
            return bytes([major << 5 | ai]) + n.to_bytes(width, "big")
    raise ValueError(n)


def encode_status(seq: int, stamp: int, source: str, state: int, detail: str) -> bytes:
    """A status message (kind 3) in core deterministic CBOR."""
    src, det = source.encode(), detail.encode()[:256]
    return b"".join([
        _head(5, 6),
        _head(0, 0), _head(0, KIND_STATUS),
        _head(0, 1), _head(0, seq),
        _head(0, 2), _head(0, stamp),
        _head(0, 3), _head(3, len(src)), src,
        _head(0, 30), _head(0, state),
        _head(0, 31), _head(3, len(det)), det,
    ])


def _read_head(buf: bytes, pos: int) -> tuple[int, int, int]:
    """(major, argument, position after the head); floats leave their bits as the argument."""
    if pos >= len(buf):
        raise BadMessage("truncated")
    ib = buf[pos]
    major, ai = ib >> 5, ib & 0x1F
    pos += 1
    if ai < 24:
        return major, ai, pos
    if ai > 27:
        raise BadMessage(f"unsupported CBOR additional info {ai}", "unsupported CBOR additional info")
    width = 1 << (ai - 24)
    if pos + width > len(buf):
        raise BadMessage("truncated")
    return major, int.from_bytes(buf[pos : pos + width], "big"), pos + width


def _skip(buf: bytes, pos: int, depth: int) -> int:
    """Skip one item (containers nest at most two deep)."""
    major, n, pos = _read_head(buf, pos)
    if major in (2, 3):
        if pos + n > len(buf):
            raise BadMessage("truncated")
        return pos + n
    if major == 6:
        raise BadMessage("tags are not allowed")
    if major in (4, 5):
        if depth >= 2:
            raise BadMessage("nested too deep")
        for _ in range(n * (2 if major == 5 else 1)):
            pos = _skip(buf, pos, depth + 1)
    return pos


def read_uint_fields(buf: bytes) -> dict[int, int]:
    """The message map's unsigned-integer values under unsigned keys (what this board needs)."""
    major, n, pos = _read_head(buf, 0)
    if major != 5:
        raise BadMessage("not a map")
    out: dict[int, int] = {}
    for _ in range(n):
        kmaj, key, pos = _read_head(buf, pos)
        if kmaj != 0:
            raise BadMessage("map keys must be unsigned integers")
        if key in out:
            raise BadMessage(f"duplicate key {key}", "duplicate key")
        vmaj, val, after = _read_head(buf, pos)
        out[key] = val if vmaj == 0 else -1
        pos = _skip(buf, pos, 1)
    if pos != len(buf):
        raise BadMessage("trailing bytes")
    return out


# ------------------------------------------------------------------ the board (no I/O)


def load_table() -> dict[str, Any]:
    """The colour table shipped next to this module."""
    text = (files("ferhal.firmware_mocks") / "led_board.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


@dataclass
class LedBoard:
    """The board's state machine: message bytes in, status message bytes out."""

    name: str = "ledboard"
    table: dict[str, Any] = field(default_factory=load_table)
    category: int | None = None
    seq: int = 0
    shown: int = 0
    errors: Counter[str] = field(default_factory=Counter)
    state: int = ONLINE
    #: statuses to send now (the fault status of a bad frame), taken by the main loop
    outbox: list[bytes] = field(default_factory=list)

    @property
    def colour(self) -> str:
        if self.category is None:
            return str(self.table["off"])
        return str(self.table["colours"][self.table["categories"][self.category]])

    @property
    def bad(self) -> int:
        return sum(self.errors.values())

    def detail(self) -> str:
        what = "off" if self.category is None else self.table["categories"][self.category]
        return f"showing {what} {self.colour}; shown {self.shown}; bad frames {self.bad}"

    def status(self, state: int | None = None) -> bytes:
        """The next status message (advances seq); in the board's own state unless ``state`` is given."""
        state = self.state if state is None else state
        msg = encode_status(self.seq, time.time_ns() // 1000, self.name, state, self.detail())
        self.seq = (self.seq + 1) % (1 << 32)
        return msg

    def bad_frame(self, reason: str, detail: str = "") -> None:
        """Count a bad frame under ``reason`` (a fixed text: the counters stay bounded), log ``detail``."""
        self.errors[reason] += 1
        log.warning("bad frame (%s); %d so far", detail or reason, self.bad)
        if self.state != FAULT:  # the first of a run is reported at once, the rest by heartbeats
            self.state = FAULT
            self.outbox.append(self.status())

    def handle(self, message: bytes) -> bytes | None:
        """Take one message; return a status message to send if what the board shows changed."""
        try:
            fields = read_uint_fields(message)
            kind = fields.get(0)
            if kind != KIND_EXPRESSION:
                if kind in (KIND_FRAME, KIND_STATUS):
                    return None  # not for a LED board
                raise BadMessage(f"kind {kind!r} unknown", "kind unknown")
            category = fields.get(10)
            if category is None or not 0 <= category <= 7:
                raise BadMessage(f"category {category!r} out of range", "category out of range")
        except BadMessage as exc:
            self.bad_frame(f"message: {exc.reason}", f"message: {exc}")
            return None
        self.shown += 1
        if category == self.category and self.state == ONLINE:
            return None
        self.category = category
        self.state = ONLINE
        log.info("showing %s %s", self.table["categories"][category], self.colour)
        return self.status()


class StreamReceiver:
    """Splits a byte stream at 0x00 and unframes each piece (bounded buffer)."""

    def __init__(self, board: LedBoard) -> None:
        self.board = board
        self.buf = bytearray()
        self.overflow = False

    def feed(self, chunk: bytes) -> list[bytes]:
        out = []
        for b in chunk:
            if b != 0:
                if len(self.buf) > MAX_MESSAGE + 8:
                    self.overflow = True
                else:
                    self.buf.append(b)
                continue
            content, over = bytes(self.buf), self.overflow
            self.buf.clear()
            self.overflow = False
            if over:
                self.board.bad_frame("frame: oversize")
            elif content:
                try:
                    out.append(from_frame(content))
                except BadMessage as exc:
                    self.board.bad_frame(f"frame: {exc.reason}", f"frame: {exc}")
        return out


# ------------------------------------------------------------------ transports


class PtyTransport:
    """The board's serial port: the master side of a pseudo-terminal (the slave is for the host)."""

    def __init__(self) -> None:
        import tty

        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)  # with nobody reading, a full pty must not hang the board
        self.path = os.ttyname(self.slave)
        self.tx_dropped = 0

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.master], [], [], timeout)
        if not r:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def write_message(self, message: bytes) -> None:
        data = to_frame(message)
        deadline = time.monotonic() + 1.0
        while data:
            try:
                n = os.write(self.master, data)
            except BlockingIOError:
                if time.monotonic() > deadline:  # nobody has read for a while: drop, like a UART FIFO
                    self.tx_dropped += 1
                    log.debug("pty full: dropped an outgoing frame (%d so far)", self.tx_dropped)
                    return
                select.select([], [self.master], [], 0.1)
                continue
            data = data[n:]

    def close(self) -> None:
        os.close(self.master)
        os.close(self.slave)


class CanTransport:
    """The board on CAN: one message per ISO-TP transfer (can-isotp over python-can)."""

    def __init__(self, interface: str, channel: str, rx_id: int, tx_id: int, extended: bool, fd: bool) -> None:
        import can
        import isotp

        kw: dict[str, Any] = {"fd": True} if fd else {}
        self.bus = can.Bus(interface=interface, channel=channel, **kw)
        self.notifier = can.Notifier(self.bus, [], timeout=0.05)
        mode = isotp.AddressingMode.Normal_29bits if extended else isotp.AddressingMode.Normal_11bits
        self.stack = isotp.NotifierBasedCanStack(
            self.bus, self.notifier, address=isotp.Address(mode, rxid=rx_id, txid=tx_id),
            params={"tx_data_length": 64 if fd else 8, "can_fd": fd, "blocking_send": True,
                    "max_frame_size": MAX_MESSAGE},
        )
        self.stack.start()
        self.path = f"{interface}:{channel} rx=0x{rx_id:X} tx=0x{tx_id:X}{' fd' if fd else ''}"

    def read_messages(self, timeout: float) -> list[bytes]:
        data = self.stack.recv(block=True, timeout=timeout)
        return [] if data is None else [bytes(data)]

    def write_message(self, message: bytes) -> None:
        try:
            self.stack.send(message, send_timeout=2.0)
        except Exception as exc:  # no peer listening: the board carries on
            log.warning("CAN send failed: %s", exc)

    def close(self) -> None:
        self.stack.stop()
        self.notifier.stop(timeout=1.0)
        self.bus.shutdown()


# ------------------------------------------------------------------ main loop


def run(board: LedBoard, transport: Any, stop: threading.Event, heartbeat: float) -> None:
    """Serve until ``stop`` is set: status on start, on change and every ``heartbeat`` seconds."""
    transport.write_message(board.status())
    next_beat = time.monotonic() + heartbeat if heartbeat > 0 else None
    receiver = StreamReceiver(board) if isinstance(transport, PtyTransport) else None
    while not stop.is_set():
        timeout = 0.2 if next_beat is None else max(0.0, min(0.2, next_beat - time.monotonic()))
        if receiver is not None:
            messages = receiver.feed(transport.read(timeout))
        else:
            messages = transport.read_messages(timeout)
        for fault in board.outbox:  # fault statuses of bad frames, in order
            transport.write_message(fault)
        board.outbox.clear()
        for message in messages:
            reply = board.handle(message)
            for early in board.outbox:
                transport.write_message(early)
            board.outbox.clear()
            if reply is not None:
                transport.write_message(reply)
        if next_beat is not None and time.monotonic() >= next_beat:
            transport.write_message(board.status())
            next_beat = time.monotonic() + heartbeat
    transport.write_message(board.status(OFFLINE))


def _int(text: str) -> int:
    return int(text, 0)


def _version() -> str:
    """The installed package's version, as every ferhal command reports it."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ferhal")
    except PackageNotFoundError:
        return "unknown (not installed)"


def main(argv: list[str] | None = None) -> int:
    """Start the board and print where it is (the pty path, or the CAN channel and IDs)."""
    p = argparse.ArgumentParser(prog="ferhal-mock led-board", description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("--name", default="ledboard",
                   help="the board's source name in its status messages (default ledboard)")
    p.add_argument("--heartbeat", type=float, default=5.0,
                   help="seconds between status messages, 0: off (default 5)")
    p.add_argument("--can-channel", help="serve on this CAN channel (default: a pseudo-terminal)")
    p.add_argument("--can-interface", default="virtual", help="python-can interface (default: virtual)")
    p.add_argument("--rx-id", type=_int, default=0x7E0, help="ID the board listens on (default 0x7E0)")
    p.add_argument("--tx-id", type=_int, default=0x7E8, help="ID the board sends on (default 0x7E8)")
    p.add_argument("--extended-id", action="store_true", help="29-bit arbitration IDs")
    p.add_argument("--fd", action="store_true", help="CAN FD frames")
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.add_argument("-q", "--quiet", action="store_true")
    # not ferhal.clihelp: the board imports nothing of ferhal (it is written like firmware)
    p.add_argument("--version", action="version", version=f"{p.prog} {_version()}")
    args = p.parse_args(argv)
    level = logging.ERROR if args.quiet else logging.DEBUG if args.verbose > 1 else (
        logging.INFO if args.verbose else logging.WARNING)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")

    import re

    if not re.fullmatch(r"[a-z0-9_.\-]{1,32}", args.name):
        print(f"ferhal-mock led-board: --name {args.name!r}: must be 1..32 of [a-z0-9_.-]", file=sys.stderr)
        return 2
    try:
        transport: Any
        if args.can_channel:
            transport = CanTransport(args.can_interface, args.can_channel, args.rx_id, args.tx_id,
                                     args.extended_id, args.fd)
        else:
            transport = PtyTransport()
    except Exception as exc:  # cannot start: one line, non-zero, naming the CAN channel (a pty names itself)
        where = f" on CAN {args.can_interface}:{args.can_channel}" if args.can_channel else ""
        print(f"ferhal-mock led-board: cannot start{where}: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    board = LedBoard(name=args.name)
    print(transport.path, flush=True)
    try:
        run(board, transport, stop, args.heartbeat)
    finally:
        transport.close()
    log.info("stopped; shown %d, bad frames %d", board.shown, board.bad)
    return 0


if __name__ == "__main__":
    sys.exit(main())
