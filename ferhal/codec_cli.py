"""``ferhal encode`` and ``ferhal decode``: protocol v1 by hand, for debugging links and firmware."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

from ferhal.clihelp import finish
from ferhal.protocol import (
    Deframer,
    Encoding,
    Expression,
    ExpressionMessage,
    FrameMessage,
    ProtocolError,
    State,
    StatusMessage,
    decode,
    encode,
    frame,
    now_us,
    to_plain,
)


def _enum_arg(cls: type) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        try:
            return cls[text.upper()] if not text.isdigit() else cls(int(text))  # type: ignore[index, call-arg]
        except (KeyError, ValueError):
            names = ", ".join(m.name.lower() for m in cls)  # type: ignore[attr-defined]
            raise argparse.ArgumentTypeError(f"{text!r} is not one of {names}") from None

    parse.__name__ = cls.__name__.lower()
    return parse


def _numbers(n: int, cast: Callable[[str], Any], what: str) -> Callable[[str], list[Any]]:
    """An argparse type for ``n`` comma-separated numbers made with ``cast``."""

    def parse(text: str) -> list[Any]:
        parts = [p for p in text.replace(",", " ").split() if p]
        if len(parts) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated {what}, got {len(parts)}")
        try:
            return [cast(p) for p in parts]
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return parse


#: ``--encoding`` names for frames; ``auto`` tells JPEG from PNG by the file's first bytes
ENCODING_NAMES = ("auto", *(e.name.lower() for e in Encoding))


def add_header_arguments(p: argparse.ArgumentParser, source: str = "ferhal", aliases: tuple[str, ...] = ()) -> None:
    """The fields every message has: --source (and ``aliases``), --seq, --stamp."""
    p.add_argument("--source", *aliases, default=source,
                   help="who sends it: 1..32 characters of [a-z0-9_.-] (default %(default)s)")
    p.add_argument("--seq", type=int, default=0, help="sequence number (default %(default)s)")
    p.add_argument("--stamp", type=int, default=None, help="microseconds since the epoch (default now)")


def add_expression_arguments(p: argparse.ArgumentParser) -> None:
    """The fields of an expression message (kind 1); only --category is required."""
    p.add_argument("--category", type=_enum_arg(Expression), required=True, help="name or code, e.g. happy")
    p.add_argument("--confidence", type=float, help="0..1 (default not sent)")
    p.add_argument("--scores", type=_numbers(8, float, "numbers"),
                   help="8 comma-separated probabilities, in category order (default not sent)")
    p.add_argument("--votes", type=_numbers(8, int, "integers"),
                   help="8 comma-separated vote counts (default not sent)")
    p.add_argument("--valence", type=float, help="-1..1 (default not sent)")
    p.add_argument("--arousal", type=float, help="0..1 (default not sent)")
    p.add_argument("--face", type=_numbers(4, int, "integers"), help="face box x,y,w,h in pixels (default not sent)")
    p.add_argument("--frame", type=int, help="seq of the frame it was inferred from (default not sent)")
    p.add_argument("--raw", type=_enum_arg(Expression), help="per-frame category before smoothing (default not sent)")


def add_status_arguments(p: argparse.ArgumentParser) -> None:
    """The fields of a status message (kind 3)."""
    p.add_argument("--state", type=_enum_arg(State), required=True, help="offline, online or fault")
    p.add_argument("--detail", help="free text, at most 256 UTF-8 bytes (default not sent)")


def _encode_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ferhal encode", description="Build a protocol v1 message and print it.")
    sub = ap.add_subparsers(dest="kind", required=True)
    e = sub.add_parser("expression", help="an expression message (kind 1)",
                       description="Build an expression message (kind 1) and print it.")
    add_expression_arguments(e)
    s = sub.add_parser("status", help="a status message (kind 3)", description="Build a status message (kind 3).")
    add_status_arguments(s)
    f = sub.add_parser("frame", help="a frame message (kind 2) from an image file",
                       description="Build a frame message (kind 2) from an image file, checked against its header.")
    f.add_argument("image", help="a JPEG or PNG file (sent as is), or raw pixels with --encoding bgr8|rgb8|mono8")
    f.add_argument("--width", type=int, required=True, help="image width in pixels, checked against the file")
    f.add_argument("--height", type=int, required=True, help="image height in pixels, checked against the file")
    f.add_argument("--encoding", choices=ENCODING_NAMES, default="auto",
                   help="image encoding; auto tells JPEG from PNG by the first bytes (default %(default)s)")
    for kind in (e, s, f):
        add_header_arguments(kind)
        out = kind.add_mutually_exclusive_group()
        out.add_argument("--json", action="store_true", help="print one JSON object instead of text")
        out.add_argument("--hex", action="store_true",
                         help="print only the message bytes as hex, one line (for ferhal decode -)")
        out.add_argument("--framed", action="store_true",
                         help="print only the framed bytes as hex, one line (for ferhal decode --framed -)")
    return finish(ap)


def build_message(args: argparse.Namespace) -> ExpressionMessage | StatusMessage | FrameMessage:
    """The message the parsed arguments describe; ProtocolError for a bad field, OSError for an unreadable image."""
    common = {"source": args.source, "seq": args.seq, "stamp": now_us() if args.stamp is None else args.stamp}
    if args.kind == "expression":
        return ExpressionMessage(
            category=args.category, confidence=args.confidence, scores=args.scores, votes=args.votes,
            valence=args.valence, arousal=args.arousal, face=args.face, frame=args.frame, raw=args.raw,
            **common,
        )
    if args.kind == "status":
        return StatusMessage(state=args.state, detail=args.detail, **common)
    with open(args.image, "rb") as fh:
        data = fh.read(MAX_IMAGE_BYTES + 1)
    if len(data) > MAX_IMAGE_BYTES:
        raise ProtocolError(f"{args.image}: larger than {MAX_IMAGE_BYTES >> 20} MiB, too big for one frame")
    enc = image_encoding(data, args.encoding, args.width, args.height, args.image)
    return FrameMessage(width=args.width, height=args.height, encoding=enc, data=data, **common)


#: an image file read for ``ferhal encode frame`` (16384 x 16384 mono8 is 256 MiB; nothing sane is larger)
MAX_IMAGE_BYTES = 256 << 20
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_JPEG_MAGIC = b"\xff\xd8\xff"


def sniff(data: bytes) -> Encoding | None:
    """JPEG or PNG by the file's magic bytes; None for anything else."""
    if data.startswith(_PNG_MAGIC):
        return Encoding.PNG
    if data.startswith(_JPEG_MAGIC):
        return Encoding.JPEG
    return None


def image_encoding(data: bytes, name: str, width: int, height: int, path: str = "image") -> Encoding:
    """The encoding ``name`` (or ``auto``) checked against the bytes: magic bytes and the header's size."""
    found = sniff(data)
    if name == "auto":
        if found is None:
            raise ProtocolError(f"{path}: neither a JPEG nor a PNG file; for raw pixels give --encoding bgr8, "
                                "rgb8 or mono8")
        enc = found
    else:
        enc = Encoding[name.upper()]
        if not enc.is_raw and found != enc:
            what = found.name.lower() if found is not None else "neither JPEG nor PNG"
            raise ProtocolError(f"{path}: --encoding {name} but the file is {what}")
    if enc.is_raw:
        return enc  # the message checks width x height x channels against the size
    from ferhal.fer.images import header_size

    size = header_size(data, int(enc))
    if size is None:
        raise ProtocolError(f"{path}: no image size in its {enc.name.lower()} header (corrupt or truncated?)")
    if size != (width, height):
        raise ProtocolError(f"{path}: the image is {size[0]}x{size[1]} but --width/--height say {width}x{height}")
    return enc


def _print(msg: ExpressionMessage | StatusMessage | FrameMessage, as_json: bool, extra: dict | None = None) -> None:
    wire = encode(msg)
    framed = frame(msg)
    plain = to_plain(msg, data="size", names=True)
    if as_json:
        print(json.dumps({"message": plain, "hex": wire.hex(), "framed": framed.hex(), "bytes": len(wire),
                          **(extra or {})}))
        return
    print("message:", json.dumps(plain))
    print(f"cbor ({len(wire)} bytes):  ", wire.hex(" ") if len(wire) <= 256 else wire[:256].hex(" ") + " ...")
    print(f"framed ({len(framed)} bytes):", framed.hex(" ") if len(framed) <= 256 else framed[:256].hex(" ") + " ...")


def encode_main(argv: list[str]) -> int:
    """``ferhal encode KIND --field value ...``; 2 with one line when a value is bad."""
    args = _encode_parser().parse_args(argv)
    try:
        msg = build_message(args)
    except ProtocolError as exc:
        print(f"ferhal encode: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"ferhal encode: cannot read the image: {exc.strerror or exc}: {args.image}", file=sys.stderr)
        return 2
    if args.hex:
        print(encode(msg).hex())
    elif args.framed:
        print(frame(msg).hex())
    else:
        _print(msg, args.json)
    return 0


#: hex text read by ``ferhal decode`` (twice the largest message the deframer accepts, plus spacing)
MAX_HEX_CHARS = 3 << 24


def _decode_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ferhal decode", description="Decode protocol v1 bytes given as hex.")
    ap.add_argument("hex", help="hex bytes (spaces allowed), or - to read hex from standard input")
    ap.add_argument("--framed", action="store_true", help="the bytes are a framed stream (COBS + CRC + 00)")
    ap.add_argument("--json", action="store_true", help="print JSON objects instead of text")
    return finish(ap)


def _looks_framed(data: bytes) -> bool:
    """Whether ``data`` is a clean framed stream: every frame in it deframes and decodes."""
    if not data.endswith(b"\x00"):
        return False
    d = Deframer(max_message_size=1 << 24)
    return bool(d.feed(data)) and not d.dropped


def decode_main(argv: list[str]) -> int:
    """``ferhal decode HEX|-``: a bare message, or a framed stream with ``--framed``."""
    args = _decode_parser().parse_args(argv)
    text = sys.stdin.read(MAX_HEX_CHARS + 1) if args.hex == "-" else args.hex
    if len(text) > MAX_HEX_CHARS:
        print(f"ferhal decode: more than {MAX_HEX_CHARS} characters of input; decode smaller pieces",
              file=sys.stderr)
        return 2
    try:
        data = bytes.fromhex("".join(text.split()))
    except ValueError as exc:
        print(f"ferhal decode: not hex ({exc}): give the bytes as hex digits, e.g. from ferhal encode ... --hex",
              file=sys.stderr)
        return 2
    try:
        if args.framed:
            d = Deframer(max_message_size=1 << 24)
            msgs = d.feed(data)
            for m in msgs:
                _print(m, args.json)
            if d.dropped:
                print(f"ferhal decode: dropped {d.dropped} bad frame(s): {dict(d.errors)}; last: {d.last_error}",
                      file=sys.stderr)
                return 1
            return 0
        msg = decode(data)
    except ProtocolError as exc:
        if not args.framed and _looks_framed(data):
            print(f"ferhal decode: these bytes are a framed stream (COBS + CRC + 00), not a bare message: "
                  f"add --framed (bare decode said: {exc})", file=sys.stderr)
            return 2
        print(f"ferhal decode: {exc}", file=sys.stderr)
        return 1
    _print(msg, args.json)
    return 0


def main(argv: list[str]) -> int:
    """Entry from ``ferhal``: argv[0] is ``encode`` or ``decode``."""
    return encode_main(argv[1:]) if argv[0] == "encode" else decode_main(argv[1:])
