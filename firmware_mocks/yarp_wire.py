"""The mocks' own small YARP wire code (docs/YARP.md), written apart from ``ferhal.yarp`` on purpose.

The YARP mocks import nothing of the client they test, so a shared misreading of the spec cannot
hide a bug: bottles (encode a few types, decode all YARP 3 types a face needs), the tcp carrier's
server side (header, index, ``~d``/``~D``, acks) and the text carrier's lines.
"""

from __future__ import annotations

import os
import re
import socket
import struct
from pathlib import Path
from typing import Any

T_INT, T_VOCAB, T_FLOAT, T_STRING, T_BLOB, T_LIST, T_INT64 = 1, 9, 10, 4, 12, 256, 17
LIMIT = 1 << 20


class WireError(Exception):
    """The peer sent something the mock does not accept."""


class Vocab(str):
    """A vocab in a mock's bottle (``[ok]``)."""


def _vocab_int(text: str) -> int:
    return int.from_bytes(text.encode("ascii")[:4].ljust(4, b"\0"), "little")


def pack(items: list) -> bytes:
    """A generic (tagged) bottle: the mock always sends the generic form, which every YARP accepts."""
    out = [struct.pack("<ii", T_LIST, len(items))]
    for item in items:
        if isinstance(item, Vocab):
            out.append(struct.pack("<iI", T_VOCAB, _vocab_int(item)))
        elif isinstance(item, str):
            raw = item.encode()
            out.append(struct.pack("<ii", T_STRING, len(raw)) + raw)
        elif isinstance(item, bool):
            raise WireError("no booleans")
        elif isinstance(item, int):
            out.append(struct.pack("<ii", T_INT, item))
        elif isinstance(item, float):
            out.append(struct.pack("<id", T_FLOAT, item))
        elif isinstance(item, list):
            out.append(pack(item))  # its header (256, count) doubles as its tag
        else:
            raise WireError(f"cannot send {item!r}")
    return b"".join(out)


def unpack(data: bytes) -> list:
    """The items of a binary bottle; WireError on anything malformed."""
    items, pos = _unpack_list(data, 0, 0)
    if pos != len(data):
        raise WireError("trailing bytes after bottle")
    return items


def _int(data: bytes, pos: int) -> tuple[int, int]:
    if pos + 4 > len(data):
        raise WireError("truncated")
    return struct.unpack_from("<i", data, pos)[0], pos + 4


def _unpack_list(data: bytes, pos: int, depth: int) -> tuple[list, int]:
    tag, pos = _int(data, pos)
    if not tag & T_LIST:
        raise WireError(f"bottle starts with tag {tag}")
    return _body(data, pos, tag - T_LIST, depth)


def _body(data: bytes, pos: int, sub: int, depth: int) -> tuple[list, int]:
    if depth > 8:  # checked per nested list: a hostile sender's deep nesting is refused, not a RecursionError
        raise WireError("too deep")
    count, pos = _int(data, pos)
    if count < 0 or count * 4 > len(data) - pos + 4 * (count == 0):
        raise WireError(f"bad count {count}")
    out: list[Any] = []
    for _ in range(count):
        item: Any
        tag = sub
        if not sub:
            tag, pos = _int(data, pos)
        if tag & T_LIST:
            item, pos = _body(data, pos, tag - T_LIST, depth + 1)
        elif tag in (T_INT, T_VOCAB):
            value, pos = _int(data, pos)
            item = Vocab((value & 0xFFFFFFFF).to_bytes(4, "little").rstrip(b"\0").decode("latin-1")) \
                if tag == T_VOCAB else value
        elif tag == T_FLOAT:
            if pos + 8 > len(data):
                raise WireError("truncated")
            item, pos = struct.unpack_from("<d", data, pos)[0], pos + 8
        elif tag == T_INT64:
            if pos + 8 > len(data):
                raise WireError("truncated")
            item, pos = struct.unpack_from("<q", data, pos)[0], pos + 8
        elif tag in (T_STRING, T_BLOB):
            n, pos = _int(data, pos)
            if n < 0 or pos + n > len(data):
                raise WireError(f"bad length {n}")
            raw, pos = data[pos:pos + n], pos + n
            item = raw if tag == T_BLOB else raw.rstrip(b"\0").decode("utf-8", "replace")
        else:
            raise WireError(f"tag {tag} not understood")
        out.append(item)
    return out, pos


_TOKEN = re.compile(r'\s*(?:"((?:[^"\\]|\\.)*)"|\[([^\]\s]{1,4})\]|([^\s()"]+)|(\()|(\)))')


def parse_text(line: str) -> list:
    """A bottle from YARP's text form (``set all hap``, ``"two words"``, ``[ok]``, ``(1 2)``)."""
    stack: list[list] = [[]]
    pos = 0
    line = line.strip()
    while pos < len(line):
        m = _TOKEN.match(line, pos)
        if not m:
            raise WireError(f"cannot read {line[pos:pos + 20]!r}")
        pos = m.end()
        quoted, vocab, word, opening, closing = m.groups()
        if quoted is not None:
            stack[-1].append(quoted.replace('\\"', '"').replace("\\\\", "\\"))
        elif vocab is not None:
            stack[-1].append(Vocab(vocab))
        elif opening:
            stack.append([])
        elif closing:
            if len(stack) == 1:
                raise WireError("unbalanced )")
            inner = stack.pop()
            stack[-1].append(inner)
        else:  # the token's only other alternative: a bare word
            try:
                stack[-1].append(int(word))
            except ValueError:
                try:
                    stack[-1].append(float(word) if "." in word else word)
                except ValueError:
                    stack[-1].append(word)
    if len(stack) != 1:
        raise WireError("unbalanced (")
    return stack[0]


def show_text(items: list) -> str:
    """A bottle in YARP's text form, for the text carrier's replies and the mocks' logs."""
    words = []
    for item in items:
        if isinstance(item, Vocab):
            words.append(f"[{item}]")
        elif isinstance(item, str):
            words.append(item if re.fullmatch(r"[A-Za-z_/][\w/.\-]*", item) else
                         '"' + item.replace("\\", "\\\\").replace('"', '\\"') + '"')
        elif isinstance(item, list):
            words.append("(" + show_text(item) + ")")
        else:
            words.append(str(item))
    return " ".join(words)


def recv_exact(sock: socket.socket, n: int) -> bytes:
    """Exactly n bytes or WireError (peer gone)."""
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise WireError("peer closed")
        buf += chunk
    return buf


def recv_line(sock: socket.socket, limit: int = 65536) -> str:
    """One ``\\n``-terminated line (CR stripped), at most ``limit`` bytes."""
    buf = bytearray()
    while not buf.endswith(b"\n"):
        chunk = sock.recv(1)
        if not chunk:
            raise WireError("peer closed")
        buf += chunk
        if len(buf) > limit:
            raise WireError("line too long")
    return buf.decode("utf-8", "replace").rstrip("\r\n")


def read_message(sock: socket.socket) -> bytes:
    """One tcp-carrier message after its ``YA 0A 00 00 00 RP``: the index, then the blocks, joined."""
    head = recv_exact(sock, 8)
    if head[:2] != b"YA" or head[6:] != b"RP":
        raise WireError(f"expected a message header, got {head!r}")
    index_len = struct.unpack("<i", head[2:6])[0]
    if index_len != 10:
        raise WireError(f"index header of {index_len} bytes")
    index = recv_exact(sock, 10)
    blocks, replies = index[0], index[1]
    lengths = struct.unpack(f"<{blocks}i", recv_exact(sock, 4 * blocks)) if blocks else ()
    recv_exact(sock, 4 * replies)
    if any(n < 0 for n in lengths) or sum(lengths) > LIMIT:
        raise WireError(f"block lengths {lengths}")
    return b"".join(recv_exact(sock, n) for n in lengths)


ACK = b"YA\0\0\0\0RP"


def conf_server() -> tuple[str, int] | None:
    """The name server from the user's yarp.conf (the mocks' own reading of YARP's lookup rule)."""
    env = os.environ
    if env.get("YARP_CONFIG_HOME"):
        folder = Path(env["YARP_CONFIG_HOME"])
    elif env.get("XDG_CONFIG_HOME"):
        folder = Path(env["XDG_CONFIG_HOME"]) / "yarp"
    else:
        folder = Path.home() / ".config" / "yarp"
    ns = env.get("YARP_NAMESPACE", "").strip()
    path = folder / ("yarp.conf" if ns in ("", "/root") else ns.replace("/", "_") + ".conf")
    try:
        words = path.read_text(encoding="utf-8", errors="replace")[:4096].split()
        return words[0], int(words[1])
    except (OSError, IndexError, ValueError):
        return None


def name_request(server: tuple[str, int], line: str, timeout: float = 5.0) -> str:
    """One NAME_SERVER request; the reply text up to the end marker."""
    with socket.create_connection(server, timeout=timeout) as sock:
        sock.sendall(f"NAME_SERVER {line}\n".encode())
        data = b""
        while b"*** end of message" not in data and len(data) < 65536:
            chunk = sock.recv(4096)
            if not chunk:
                break
            data += chunk
    return data.decode("utf-8", "replace")
