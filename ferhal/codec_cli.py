"""``ferhal encode`` and ``ferhal decode``: protocol v1 by hand, for debugging links and firmware."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any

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


def _encode_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ferhal encode", description="Build a protocol v1 message and print it.")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--source", default="ferhal", help="1..32 characters of [a-z0-9_.-] (default ferhal)")
    common.add_argument("--seq", type=int, default=0, help="sequence number (default 0)")
    common.add_argument("--stamp", type=int, default=None, help="microseconds since the epoch (default now)")
    common.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    sub = ap.add_subparsers(dest="kind", required=True)
    e = sub.add_parser("expression", parents=[common], help="an expression message (kind 1)")
    e.add_argument("--category", type=_enum_arg(Expression), required=True, help="name or code, e.g. happy")
    e.add_argument("--confidence", type=float)
    e.add_argument("--scores", type=_numbers(8, float, "numbers"), help="8 comma-separated probabilities")
    e.add_argument("--votes", type=_numbers(8, int, "integers"), help="8 comma-separated vote counts")
    e.add_argument("--valence", type=float)
    e.add_argument("--arousal", type=float)
    e.add_argument("--face", type=_numbers(4, int, "integers"), help="x,y,w,h")
    e.add_argument("--frame", type=int, help="seq of the frame it was inferred from")
    e.add_argument("--raw", type=_enum_arg(Expression), help="per-frame category before smoothing")
    s = sub.add_parser("status", parents=[common], help="a status message (kind 3)")
    s.add_argument("--state", type=_enum_arg(State), required=True, help="offline, online or fault")
    s.add_argument("--detail")
    f = sub.add_parser("frame", parents=[common], help="a frame message (kind 2) from an image file")
    f.add_argument("image", help="a JPEG or PNG file, sent as is")
    f.add_argument("--width", type=int, required=True)
    f.add_argument("--height", type=int, required=True)
    return ap


def _build(args: argparse.Namespace) -> ExpressionMessage | StatusMessage | FrameMessage:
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
        data = fh.read()
    enc = Encoding.PNG if data[:8] == b"\x89PNG\r\n\x1a\n" else Encoding.JPEG
    return FrameMessage(width=args.width, height=args.height, encoding=enc, data=data, **common)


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
    """``ferhal encode KIND --field value ...``."""
    args = _encode_parser().parse_args(argv)
    try:
        msg = _build(args)
    except ProtocolError as exc:
        print(f"ferhal encode: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"ferhal encode: cannot read the image: {exc}", file=sys.stderr)
        return 2
    _print(msg, args.json)
    return 0


def decode_main(argv: list[str]) -> int:
    """``ferhal decode HEX|-``: bare messages or a framed stream (detected by a trailing 00 delimiter)."""
    ap = argparse.ArgumentParser(prog="ferhal decode", description="Decode protocol v1 bytes given as hex.")
    ap.add_argument("hex", help="hex bytes (spaces allowed), or - to read hex from standard input")
    ap.add_argument("--framed", action="store_true", help="the bytes are a framed stream (COBS + CRC + 00)")
    ap.add_argument("--json", action="store_true", help="print JSON objects instead of text")
    args = ap.parse_args(argv)
    text = sys.stdin.read() if args.hex == "-" else args.hex
    try:
        data = bytes.fromhex("".join(text.split()))
    except ValueError as exc:
        print(f"ferhal decode: not hex: {exc}", file=sys.stderr)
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
        _print(decode(data), args.json)
    except ProtocolError as exc:
        print(f"ferhal decode: {exc}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str]) -> int:
    """Entry from ``ferhal``: argv[0] is ``encode`` or ``decode``."""
    return encode_main(argv[1:]) if argv[0] == "encode" else decode_main(argv[1:])
