"""Regenerate the protocol v1 test vectors from plain data, with cbor2 and binascii only.

Deliberately independent of ferhal's own codec: the bytes come from cbor2's canonical encoder
(core deterministic encoding; every real here is exactly representable in binary16, so cbor2
emits half floats) and the framing from a byte-by-byte COBS and binascii.crc_hqx
(CRC-16/CCITT-FALSE with init 0xFFFF). Run: ``python protocol/vectors/make_vectors.py``.
"""

from __future__ import annotations

import binascii
import json
from pathlib import Path

import cbor2

HERE = Path(__file__).parent
KEYS = {
    "kind": 0, "seq": 1, "stamp": 2, "source": 3,
    "category": 10, "confidence": 11, "votes": 12, "scores": 13, "valence": 14, "arousal": 15,
    "face": 16, "frame": 17, "raw": 18, "commands": 19, "colours": 24, "shown_at": 25,
    "width": 20, "height": 21, "encoding": 22, "data": 23,
    "state": 30, "detail": 31,
}
KINDS = {"expression": 1, "frame": 2, "status": 3}


def to_cbor_map(msg: dict) -> dict:
    out = {}
    for name, value in msg.items():
        if name == "kind":
            value = KINDS[value]
        elif name == "data":
            value = bytes.fromhex(value)
        out[KEYS[name]] = value
    return out


def cobs(data: bytes) -> bytes:
    out = bytearray([0])
    code_at, code = 0, 1
    for b in data:
        if b == 0:
            out[code_at] = code
            code_at, code = len(out), 1
            out.append(0)
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_at] = code
                code_at, code = len(out), 1
                out.append(0)
    out[code_at] = code
    return bytes(out)


def framed(body: bytes) -> bytes:
    crc = binascii.crc_hqx(body, 0xFFFF)
    return cobs(body + crc.to_bytes(2, "big")) + b"\x00"


STAMP = 1700000000000000
VALID = [
    ("spec-example", {"kind": "expression", "seq": 7, "stamp": STAMP, "source": "esr9",
                      "category": 1, "confidence": 0.875}),
    ("expression-minimal", {"kind": "expression", "seq": 0, "stamp": 0, "source": "a", "category": 0}),
    ("expression-full", {"kind": "expression", "seq": 4294967295, "stamp": STAMP, "source": "esr9",
                         "category": 6, "confidence": 0.5, "votes": [0, 1, 0, 0, 0, 0, 7, 1],
                         "scores": [0.0, 0.125, 0.0, 0.0, 0.0625, 0.0, 0.75, 0.0625],
                         "valence": -0.5, "arousal": 0.75, "face": [10, 20, 300, 300],
                         "frame": 65536, "raw": 5}),
    ("expression-contempt", {"kind": "expression", "seq": 23, "stamp": 24, "source": "model.v2-b_c",
                             "category": 7, "raw": 7}),
    ("expression-long-source", {"kind": "expression", "seq": 255, "stamp": 256, "source": "a" * 32,
                                "category": 3}),
    ("frame-jpeg", {"kind": "frame", "seq": 1, "stamp": STAMP, "source": "cam0", "width": 320,
                    "height": 240, "encoding": 0, "data": "ffd8ffe000104a46494600ffd9"}),
    ("frame-mono8", {"kind": "frame", "seq": 2, "stamp": STAMP, "source": "cam0", "width": 2,
                     "height": 2, "encoding": 4, "data": "00ff7f01"}),
    ("frame-bgr8", {"kind": "frame", "seq": 3, "stamp": STAMP, "source": "cam0", "width": 2,
                    "height": 1, "encoding": 2, "data": "0000ff00ff00"}),
    ("frame-rgb8-max", {"kind": "frame", "seq": 4, "stamp": STAMP, "source": "cam0", "width": 1,
                        "height": 1, "encoding": 3, "data": "010203"}),
    ("frame-png-zeros", {"kind": "frame", "seq": 5, "stamp": STAMP, "source": "cam0", "width": 16384,
                         "height": 16384, "encoding": 1, "data": "00" * 300}),
    ("status-online", {"kind": "status", "seq": 0, "stamp": STAMP, "source": "icub", "state": 1}),
    ("status-fault", {"kind": "status", "seq": 9, "stamp": STAMP, "source": "icub", "state": 2,
                      "detail": "serial port /dev/ttyUSB0 lost"}),
    ("status-offline-utf8", {"kind": "status", "seq": 10, "stamp": STAMP, "source": "pepper", "state": 0,
                             "detail": "arrêt demandé"}),
]

# Not deterministic encodings, but decoders MUST accept them (docs/PROTOCOL.md §1).
# (name, hex, the message they decode to)
ACCEPTED = [
    ("single-float-confidence",
     "a6000101070200036465737239" + "0a01" + "0bfa3f600000",
     {"kind": "expression", "seq": 7, "stamp": 0, "source": "esr9", "category": 1, "confidence": 0.875}),
    ("double-float-valence",
     "a6000101070200036465737239" + "0a01" + "0efbbfe0000000000000",
     {"kind": "expression", "seq": 7, "stamp": 0, "source": "esr9", "category": 1, "valence": -0.5}),
    ("unknown-keys-ignored",
     "a7000101070200036465737239" + "0a02" + "1840a1016178" + "1863820102",
     {"kind": "expression", "seq": 7, "stamp": 0, "source": "esr9", "category": 2}),
    ("keys-out-of-order",
     "a50a0303646573723900010200" + "0107",
     {"kind": "expression", "seq": 7, "stamp": 0, "source": "esr9", "category": 3}),
    ("many-unknown-keys",
     "b819" + "000101070200036465737239" + "0a01" + "".join(f"18{k:02x}00" for k in range(64, 84)),
     {"kind": "expression", "seq": 7, "stamp": 0, "source": "esr9", "category": 1}),
    ("32-unknown-keys",
     "b825" + "000101070200036465737239" + "0a01" + "".join(f"18{k:02x}00" for k in range(64, 96)),
     {"kind": "expression", "seq": 7, "stamp": 0, "source": "esr9", "category": 1}),
    ("nested-map-32-pairs",
     "a6000101070200036465737239" + "0a01" + "1840" + cbor2.dumps({k: 0 for k in range(32)}, canonical=True).hex(),
     {"kind": "expression", "seq": 7, "stamp": 0, "source": "esr9", "category": 1}),
    ("non-shortest-uint",
     "a5000101190007020003646573723918" + "0a" + "01",
     {"kind": "expression", "seq": 7, "stamp": 0, "source": "esr9", "category": 1}),
]


# What a robot shows (docs/PROTOCOL.md §1, keys 19, 24, 25): valid messages with the optional keys a
# decoder of protocol v1 before them does not know. "older" is what such a decoder gives (the
# same message without those keys); extensions.json is kept apart from valid.json because
# encoders that predate the keys (the C codec) cannot produce these bytes, only read them.
SHOWN_BASE = {"kind": "expression", "seq": 3, "stamp": STAMP, "category": 1}
EXTENSIONS = [
    ("shown-icub", {**SHOWN_BASE, "source": "icub", "commands": ["L02", "R02", "M0B", "S70"],
                    "shown_at": STAMP + 41250}),
    ("shown-pepper", {**SHOWN_BASE, "source": "pepper",
                      "commands": ["fadeRGB FaceLeds 0x00FF00 0.5", "fadeRGB ChestLeds 0x00FF00 0.5"],
                      "colours": {"FaceLeds": 0x00FF00, "ChestLeds": 0x00FF00}, "shown_at": STAMP + 7000}),
    ("shown-colours-only", {"kind": "expression", "seq": 0, "stamp": 0, "source": "p", "category": 6,
                            "colours": {"a": 0xFF0000, "bb": 0, "AllLeds": 0xFFFFFF}}),
]
NEW_KEYS = ("commands", "colours", "shown_at")


def enc(d: dict) -> str:
    """cbor2's canonical encoding of a map, as hex."""
    return cbor2.dumps(d, canonical=True).hex()


def enc_raw(pairs: list[tuple[object, object]]) -> str:
    """A map in the given pair order (duplicates allowed), each item encoded by cbor2."""
    head = bytes([0xA0 + len(pairs)]) if len(pairs) < 24 else b"\xb8" + bytes([len(pairs)])
    return head.hex() + "".join(cbor2.dumps(k).hex() + cbor2.dumps(v, canonical=True).hex() for k, v in pairs)


E = {0: 1, 1: 7, 2: 0, 3: "esr9", 10: 1}                      # a valid expression
F = {0: 2, 1: 1, 2: 0, 3: "cam", 20: 1, 21: 1, 22: 4, 23: b"\x00"}  # a valid mono8 frame
S = {0: 3, 1: 0, 2: 0, 3: "node", 30: 1}                      # a valid status


def with_(base: dict, **changes: object) -> dict:
    d = dict(base)
    for k, v in changes.items():
        key = int(k[1:])
        if v is ...:
            d.pop(key, None)
        else:
            d[key] = v
    return d


def with_keys(base: dict, keys: object, value: object = 0) -> dict:
    """``base`` plus each of ``keys`` mapped to ``value``."""
    return {**base, **{k: value for k in keys}}  # type: ignore[attr-defined]


def bomb() -> str:
    """Issue 18's message: 683 pairs nested under key 32 and 339 unknown top-level keys."""
    pairs: list[tuple[object, object]] = [(0, 1), (1, 7), (2, 0), (3, "esr9"), (10, 1)]
    nested = "b902ab" + "".join(cbor2.dumps(k).hex() + "00" for k in range(683))
    rest = "".join(cbor2.dumps(k).hex() + "00" for k in range(1000, 1339))
    return ("b9%04x" % (len(pairs) + 1 + 339) + enc_raw(pairs)[2:] + "1820" + nested + rest)


_E5 = enc_raw([(0, 1), (1, 7), (2, 0), (3, "esr9")])[2:]       # the first four pairs, no map head
INVALID = [
    ("empty", "", "not-a-map", "an empty input is not a message"),
    ("array", "820102", "not-a-map", "a message is a map"),
    ("uint", "01", "not-a-map", "a message is a map"),
    ("truncated", "a5" + _E5 + "0a", "truncated", "the category value is missing"),
    ("truncated-string", "a50001010702000364657372", "truncated", "the source string is cut short"),
    ("trailing", enc(E) + "00", "trailing-bytes", "bytes after the item"),
    ("indefinite-map", "bf" + _E5 + "0a01ff", "indefinite-length", "indefinite-length map"),
    ("indefinite-string", "a5000101070200037f6465737239ff0a01", "indefinite-length", "indefinite-length text"),
    ("indefinite-bytes", enc(with_(F, k23=...))[:0] + "a8" + enc(with_(F, k23=...))[2:] + "175f4100ff",
     "indefinite-length", "indefinite-length byte string"),
    ("tag", "a5" + _E5[:-10] + "03c0" + _E5[-10:] + "0a01", "tag", "a tagged source"),
    ("tagged-message", "c1" + enc(E), "tag", "the whole message tagged"),
    ("missing-kind", enc(with_(E, k0=...)), "missing-key", "key 0 is required"),
    ("missing-seq", enc(with_(E, k1=...)), "missing-key", "key 1 is required"),
    ("missing-stamp", enc(with_(E, k2=...)), "missing-key", "key 2 is required"),
    ("missing-source", enc(with_(E, k3=...)), "missing-key", "key 3 is required"),
    ("missing-category", enc(with_(E, k10=...)), "missing-key", "an expression needs key 10"),
    ("missing-data", enc(with_(F, k23=...)), "missing-key", "a frame needs key 23"),
    ("missing-state", enc(with_(S, k30=...)), "missing-key", "a status needs key 30"),
    ("unknown-kind", enc(with_(E, k0=4)), "out-of-range", "kind 4 is not defined"),
    ("kind-zero", enc(with_(E, k0=0)), "out-of-range", "kind 0 is not defined"),
    ("category-8", enc(with_(E, k10=8)), "out-of-range", "category is 0..7"),
    ("category-float", enc(with_(E, k10=1.0)), "wrong-type", "category is a uint"),
    ("category-negative", enc(with_(E, k10=-1)), "wrong-type", "category is a uint"),
    ("category-bool", enc(with_(E, k10=True)), "wrong-type", "category is a uint"),
    ("raw-8", enc(with_(E, k18=8)), "out-of-range", "raw is 0..7"),
    ("confidence-1.5", enc(with_(E, k11=1.5)), "out-of-range", "confidence is 0..1"),
    ("confidence-negative", enc(with_(E, k11=-0.25)), "out-of-range", "confidence is 0..1"),
    ("confidence-nan", enc(with_(E, k11=float("nan"))), "out-of-range", "NaN is out of range"),
    ("confidence-inf", enc(with_(E, k11=float("inf"))), "out-of-range", "infinity is out of range"),
    ("confidence-int", enc(with_(E, k11=1)), "wrong-type", "reals are floats"),
    ("valence-minus-2", enc(with_(E, k14=-2.0)), "out-of-range", "valence is -1..1"),
    ("arousal-negative", enc(with_(E, k15=-0.5)), "out-of-range", "arousal is 0..1"),
    ("votes-7", enc(with_(E, k12=[0] * 7)), "wrong-type", "votes has exactly 8 items"),
    ("votes-float", enc(with_(E, k12=[0.5] * 8)), "wrong-type", "votes are uints"),
    ("scores-int", enc(with_(E, k13=[0] * 8)), "wrong-type", "scores are floats"),
    ("scores-over-1", enc(with_(E, k13=[0.0] * 7 + [2.0])), "out-of-range", "scores are 0..1"),
    ("face-3", enc(with_(E, k16=[1, 2, 3])), "wrong-type", "face has 4 items"),
    ("face-negative", enc(with_(E, k16=[1, 2, -3, 4])), "wrong-type", "face values are uints"),
    ("frame-text", enc(with_(E, k17="7")), "wrong-type", "frame is a uint"),
    ("seq-2^32", enc(with_(E, k1=2**32)), "out-of-range", "seq is below 2^32"),
    ("stamp-negative", enc(with_(E, k2=-1)), "wrong-type", "stamp is a uint"),
    ("source-empty", enc(with_(E, k3="")), "out-of-range", "source is 1..32 bytes"),
    ("source-upper", enc(with_(E, k3="ESR9")), "out-of-range", "source is [a-z0-9_.-]"),
    ("source-space", enc(with_(E, k3="esr 9")), "out-of-range", "source is [a-z0-9_.-]"),
    ("source-33", enc(with_(E, k3="a" * 33)), "out-of-range", "source is at most 32 bytes"),
    ("source-bytes", enc(with_(E, k3=b"esr9")), "wrong-type", "source is a text string"),
    ("bad-utf8", "a5" + _E5[:-10] + "0362c328" + "0a01", "bad-utf8", "text must be valid UTF-8"),
    ("duplicate-key", enc_raw([(0, 1), (1, 7), (2, 0), (3, "esr9"), (10, 1), (10, 2)]), "duplicate-key",
     "a key appears twice"),
    ("text-key", enc_raw([(0, 1), (1, 7), (2, 0), (3, "esr9"), (10, 1), ("x", 1)]), "wrong-type",
     "keys are uints"),
    ("bool-key", enc_raw([(0, 1), (True, 7), (2, 0), (3, "esr9"), (10, 1)]), "wrong-type",
     "true is not the key 1"),
    ("float-key", "a5" + "00" + "01" + "f93c00" + "07" + "0200" + "0364657372390a01", "wrong-type",
     "1.0 is not the key 1"),
    ("negative-key", enc_raw([(0, 1), (1, 7), (2, 0), (3, "esr9"), (10, 1), (-1, 1)]), "wrong-type",
     "keys are uints"),
    ("too-deep", enc(with_(E, k64=[[1]])), "too-deep", "containers nest at most 2 deep"),
    ("too-deep-map", enc(with_(E, k64={1: {1: 2}})), "too-deep", "containers nest at most 2 deep"),
    ("huge-array-claim", enc(E)[:0] + "a6" + enc(E)[2:] + "18409b0000000100000000", "truncated",
     "an array longer than the input"),
    ("huge-bstr-claim", "a8" + enc(with_(F, k23=...))[2:] + "175b0000000100000000", "truncated",
     "a byte string longer than the input"),
    ("huge-map-claim", "ba00010000" + "0001", "truncated", "a map longer than the input"),
    ("width-0", enc(with_(F, k20=0)), "out-of-range", "width is 1..16384"),
    ("width-16385", enc(with_(F, k20=16385)), "out-of-range", "width is 1..16384"),
    ("height-float", enc(with_(F, k21=1.0)), "wrong-type", "height is a uint"),
    ("encoding-5", enc(with_(F, k22=5)), "out-of-range", "encoding is 0..4"),
    ("raw-size-short", enc(with_(F, k20=2)), "bad-raw-size", "mono8 2x1 needs 2 bytes"),
    ("raw-size-long", enc(with_(F, k23=b"\x00\x01")), "bad-raw-size", "mono8 1x1 needs 1 byte"),
    ("bgr8-size", enc(with_(F, k22=2)), "bad-raw-size", "bgr8 1x1 needs 3 bytes"),
    ("jpeg-empty", enc(with_(F, k22=0, k23=b"")), "bad-raw-size", "a compressed frame needs image bytes"),
    ("data-text", enc(with_(F, k23="\x00")), "wrong-type", "data is a byte string"),
    ("state-3", enc(with_(S, k30=3)), "out-of-range", "state is 0..2"),
    ("detail-257", enc(with_(S, k31="x" * 257)), "out-of-range", "detail is at most 256 bytes"),
    ("detail-bytes", enc(with_(S, k31=b"x")), "wrong-type", "detail is a text string"),
    ("too-many-unknown-keys", enc(with_keys(E, range(64, 97))), "too-many-unknown-keys",
     "at most 32 keys a decoder does not know"),
    ("too-many-unknown-small-keys", enc(with_keys(E, [*range(4, 10), *range(26, 30), *range(32, 55)])),
     "too-many-unknown-keys", "unused keys below 32 count as unknown too"),
    ("nested-map-33-pairs", enc(with_(E, k64={k: 0 for k in range(33)})), "too-many-unknown-keys",
     "a nested map holds at most 32 pairs"),
    ("nested-map-key-33-pairs", "a6" + _E5 + "0a01" + cbor2.dumps({k: 0 for k in range(33)}, canonical=True).hex()
     + "00", "too-many-unknown-keys", "a map used as a key is bounded the same way"),
    ("quadratic-bomb", bomb(), "too-many-unknown-keys",
     "683 nested pairs and 339 unknown keys: 0.67 s in the C codec before the bounds"),
    ("duplicate-unknown-key", enc_raw([(0, 1), (1, 7), (2, 0), (3, "esr9"), (10, 1), (64, 1), (65, 1), (64, 2)]),
     "duplicate-key", "an unknown key appears twice"),
    ("reserved-ai", "a5" + _E5 + "0a1c", "malformed", "additional info 28 is reserved"),
    ("stray-break", "a5" + _E5 + "0aff", "malformed", "a break outside an indefinite item"),
    ("simple-under-32", "a6" + _E5 + "0a01" + "1840f810", "malformed", "two-byte simple values start at 32"),
]

# Streams for the deframer: (name, stream hex, the valid vectors' names that come out, drops)
_FR: dict[str, bytes] = {}


def main() -> None:
    valid = []
    for name, msg in VALID:
        body = cbor2.dumps(to_cbor_map(msg), canonical=True)
        valid.append({"name": name, "message": msg, "hex": body.hex(), "framed": framed(body).hex()})
        _FR[name] = framed(body)
    accepted = [{"name": n, "hex": h, "message": m} for n, h, m in ACCEPTED]
    extensions = []
    for name, msg in EXTENSIONS:
        body = cbor2.dumps(to_cbor_map(msg), canonical=True)
        older = {k: v for k, v in msg.items() if k not in NEW_KEYS}
        extensions.append({"name": name, "message": msg, "older": older, "hex": body.hex(),
                           "framed": framed(body).hex()})
    invalid = [{"name": n, "hex": h, "rule": r, "why": w} for n, h, r, w in INVALID]
    ex, st = _FR["spec-example"], _FR["status-fault"]
    body = bytes.fromhex(str(valid[0]["hex"]))
    bad_crc = framed(body)[:-2] + bytes([framed(body)[-2] ^ 0x01]) + b"\x00"
    streams = [
        {"name": "two-frames", "hex": (ex + st).hex(), "messages": ["spec-example", "status-fault"],
         "dropped": 0},
        {"name": "bad-crc-then-good", "hex": (bad_crc + ex).hex(), "messages": ["spec-example"], "dropped": 1},
        {"name": "garbage-then-good", "hex": ("0102" + "00").replace("0102", "05ffff") + ex.hex(),
         "messages": ["spec-example"], "dropped": 1},
        {"name": "idle-delimiters", "hex": ("0000" + ex.hex() + "00"), "messages": ["spec-example"], "dropped": 0},
        {"name": "oversize-then-good", "hex": ("ff" + "01" * 5000 + "00") + ex.hex(), "messages": ["spec-example"],
         "dropped": 1, "max_message_size": 4096},
        {"name": "crc-ok-but-not-cbor", "hex": framed(b"\x82\x01\x02").hex() + st.hex(),
         "messages": ["status-fault"], "dropped": 1},
        {"name": "cut-mid-frame-then-good", "hex": ex[:10].hex() + "00" + ex.hex(), "messages": ["spec-example"],
         "dropped": 1},
    ]
    for fname, data in (("valid.json", valid), ("accepted.json", accepted), ("invalid.json", invalid),
                        ("streams.json", streams), ("extensions.json", extensions)):
        (HERE / fname).write_text(json.dumps(data, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
        print(f"wrote {fname}: {len(data)} vectors")


if __name__ == "__main__":
    main()
