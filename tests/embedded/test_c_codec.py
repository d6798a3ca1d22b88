"""The C99 codec (protocol/c) against every protocol vector and the Python codec, plain and sanitized."""

from __future__ import annotations

import struct

import pytest

from ferhal.protocol import Deframer, decode, encode, frame
from ferhal.protocol.testvectors import from_plain, load

VALID = load("valid.json")
ACCEPTED = load("accepted.json")
INVALID = load("invalid.json")
STREAMS = load("streams.json")
BY_NAME = {v["name"]: v for v in VALID}


@pytest.mark.parametrize("vec", VALID, ids=[v["name"] for v in VALID])
def test_valid_vector_encodes_to_the_same_bytes(driver, to_fields, vec) -> None:
    msg = from_plain(vec["message"])
    assert driver.ask("E " + to_fields(msg, floats="f32")) == "ok " + vec["hex"]
    assert driver.ask("EF " + to_fields(msg, floats="f32")) == "ok " + vec["framed"]
    assert driver.ask("F " + vec["hex"]) == "ok " + vec["framed"]


@pytest.mark.parametrize("vec", VALID + ACCEPTED, ids=[v["name"] for v in VALID + ACCEPTED])
def test_valid_and_accepted_vectors_decode_to_the_same_fields(driver, to_fields, vec) -> None:
    msg = from_plain(vec["message"])
    assert decode(bytes.fromhex(vec["hex"])) == msg
    assert driver.ask("D " + vec["hex"]) == "ok " + to_fields(msg)


@pytest.mark.parametrize("vec", INVALID, ids=[v["name"] for v in INVALID])
def test_invalid_vector_is_rejected_for_the_same_rule(driver, vec) -> None:
    assert driver.ask("D " + vec["hex"]) == "err " + vec["rule"]


@pytest.mark.parametrize("chunk", [0, 1, 7, 1 << 20])
@pytest.mark.parametrize("vec", STREAMS, ids=[v["name"] for v in STREAMS])
def test_stream_vector_gives_the_same_messages_and_drops(driver, to_fields, vec, chunk) -> None:
    cap = vec.get("max_message_size", 4096) + 2
    lines = driver.stream(f"S {chunk} {cap} {vec['hex']}")
    got = [line[4:] for line in lines if line.startswith("msg ")]
    assert got == [to_fields(from_plain(BY_NAME[n]["message"])) for n in vec["messages"]]
    assert lines[-1].split()[1] == f"dropped={vec['dropped']}"
    if chunk == 0:  # byte-by-byte push reports each drop as it happens
        assert sum(1 for line in lines if line.startswith("bad ")) == vec["dropped"]


def test_encoder_refuses_what_the_spec_forbids(driver, to_fields) -> None:
    """Out-of-range fields are refused by the C encoder, before rounding (1.0001 would round to 1.0)."""
    base = "kind=1 seq=1 stamp=2 source=" + b"esr9".hex()
    assert driver.ask(base + " category=8").startswith("err ")  # missing E prefix: not a command
    assert driver.ask("E " + base + " category=8") == "err out-of-range"
    assert driver.ask("E " + base + " category=1 confidence=" + struct.pack(">f", 1.0001).hex()) == "err out-of-range"
    nan = struct.pack(">f", float("nan")).hex()
    assert driver.ask("E " + base + " category=1 valence=" + nan) == "err out-of-range"
    assert driver.ask("E kind=1 seq=1 stamp=2 source=" + b"ESR".hex() + " category=1") == "err out-of-range"
    assert driver.ask("E kind=2 seq=1 stamp=2 source=6161 width=2 height=2 encoding=4 data=00") == "err bad-raw-size"
    assert driver.ask("E kind=3 seq=1 stamp=2 source=6161 state=1 detail=" + "78" * 257) == "err out-of-range"
    assert driver.ask("E kind=3 seq=1 stamp=2 source=6161 state=1 detail=c328") == "err bad-utf8"
    assert driver.ask("E kind=4 seq=1 stamp=2 source=6161") == "err out-of-range"


def _f32_samples() -> list[float]:
    import random

    rnd = random.Random(1)
    xs = [0.0, -0.0, 1.0, -1.0, 65504.0, 65519.0, 65520.0, 5.96e-8, 2.98e-8, 2.9802322e-8, 6.1e-5, 0.875,
          float("inf"), float("-inf"), 1e-30, 3.4e38]
    xs += [struct.unpack(">f", struct.pack(">I", rnd.getrandbits(32)))[0] for _ in range(400)]
    xs += [rnd.uniform(-1, 1) for _ in range(400)]
    # halfway points between neighbouring halves: ties must go to even
    for h in rnd.sample(range(0x7bff), 200):
        a = struct.unpack(">e", struct.pack(">H", h))[0]
        b = struct.unpack(">e", struct.pack(">H", h + 1))[0]
        xs.append((a + b) / 2)
    return [x for x in xs if x == x]


def _py_half(x: float) -> str:
    """Reference rounding of a float32 to binary16 (struct's 'e', nearest even; overflow is inf)."""
    x = struct.unpack(">f", struct.pack(">f", x))[0]
    try:
        return struct.pack(">e", x).hex()
    except OverflowError:
        return "fc00" if x < 0 else "7c00"


def test_half_conversion_rounds_to_nearest_even_like_python(driver) -> None:
    for x in _f32_samples():
        bits = struct.pack(">f", x).hex()
        assert driver.ask("H " + bits) == "ok " + _py_half(x), x


def test_half_to_float_is_exact_for_every_half(driver) -> None:
    for h in range(0, 0x10000, 7):
        if (h & 0x7C00) == 0x7C00 and h & 0x3FF:
            continue  # NaN payloads: not compared
        want = struct.pack(">f", struct.unpack(">e", struct.pack(">H", h))[0]).hex()
        assert driver.ask(f"HF {h:04x}") == "ok " + want


def test_deframer_resynchronises_and_keeps_the_next_frame(driver, to_fields) -> None:
    """A frame cut short by garbage, a long run of non-zero bytes, then good frames: Python and C agree."""
    good = [from_plain(v["message"]) for v in VALID if v["message"]["kind"] != "frame"]
    stream = b"\x00\x00" + frame(good[0])[:9] + b"\x00" + bytes(range(1, 256)) * 30 + b"\x00"
    stream += b"".join(frame(m) for m in good)
    d = Deframer(max_message_size=4096)
    want = d.feed(stream)
    lines = driver.stream(f"S 5 4098 {stream.hex()}")
    assert [line[4:] for line in lines if line.startswith("msg ")] == [to_fields(m) for m in want]
    assert lines[-1].split()[1] == f"dropped={d.dropped}"
    assert want == good


def test_encode_matches_python_for_a_large_frame(driver, to_fields) -> None:
    from ferhal.protocol import Encoding, FrameMessage

    data = bytes((i * 7) % 256 for i in range(64 * 48 * 3))
    msg = FrameMessage(width=64, height=48, encoding=Encoding.RGB8, data=data, source="cam0", seq=9, stamp=10)
    assert driver.ask("E " + to_fields(msg, floats="f32")) == "ok " + encode(msg).hex()
    assert driver.ask("EF " + to_fields(msg, floats="f32")) == "ok " + frame(msg).hex()
    assert driver.ask("D " + encode(msg).hex()) == "ok " + to_fields(msg)


def test_map_keys_must_be_unsigned_integers(driver) -> None:
    """docs/PROTOCOL.md: a map with unsigned-integer keys. true or 1.0 in place of the key 1 is refused
    where it stands, by both codecs (Python equates True and 1.0 with 1, so it must check the type)."""
    from ferhal.protocol import ProtocolError, decode

    for hexed in ("a50001f50702000364657372390a01", "a50001f93c000702000364657372390a01",
                  "a600010107f93c000702000364657372390a01"):
        assert driver.ask("D " + hexed) == "err wrong-type"
        with pytest.raises(ProtocolError, match="keys must be unsigned integers"):
            decode(bytes.fromhex(hexed))


def test_readme_example_builds_and_runs(tmp_path, c_compile) -> None:
    """protocol/c/tests/example.c (the README's example) under the strict flags and the sanitizers."""
    import subprocess

    exe = c_compile(tmp_path / "example", ["ferhal_proto.c", "tests/example.c"], c_compile.SANITIZE)
    assert subprocess.run([str(exe)], timeout=30).returncode == 0


@pytest.mark.parametrize("size", [250, 251, 252, 253, 254, 255, 508, 509, 1000, 4000])
def test_long_zero_free_frames_cross_the_deframer(driver, to_fields, size) -> None:
    """COBS groups of 254 bytes (code 0xFF, no implied zero) around every boundary, in C and Python."""
    from ferhal.protocol import Encoding, FrameMessage

    msg = FrameMessage(width=1, height=1, encoding=Encoding.JPEG, data=bytes(i % 255 + 1 for i in range(size)),
                       source="cam0", seq=300, stamp=70000)
    stream = frame(msg) * 2
    assert Deframer().feed(stream) == [msg, msg]
    assert driver.ask("EF " + to_fields(msg, floats="f32")) == "ok " + frame(msg).hex()
    for chunk in (0, 13):
        lines = driver.stream(f"S {chunk} 4098 {stream.hex()}")
        assert lines[:-1] == ["msg " + to_fields(msg)] * 2 and "dropped=0" in lines[-1]


UTF8_CASES = [
    "c328", "c0af", "c1bf", "e08080", "e09fbf", "eda080", "edbfbf", "ed9fbf", "efbfbf", "f0808080",
    "f08fbfbf", "f0908080", "f48fbfbf", "f4908080", "f5808080", "ff", "80", "e282", "e282ac", "f09f9880",
    "f09f98", "c2a0", "7f", "00", "e2ac82",
]


@pytest.mark.parametrize("text", UTF8_CASES)
def test_utf8_edge_cases_get_pythons_verdict(driver, text) -> None:
    """Overlongs, surrogates, beyond U+10FFFF, truncated sequences: C rejects exactly what Python rejects."""
    from ferhal.protocol import ProtocolError, decode

    t = bytes.fromhex(text)
    head = bytes([0x60 + len(t)])
    base = bytes.fromhex("a600030100020003646e6f6465181e01181f")  # status, detail = <text>
    data = base + head + t
    try:
        decode(data)
        want = "ok"
    except ProtocolError:
        want = "err"
    assert driver.ask("D " + data.hex()).split()[0] == want
    # the same text under an unknown key, which is skipped but must still be valid UTF-8
    data2 = bytes.fromhex("a600030100020003646e6f6465181e011840") + head + t
    try:
        decode(data2)
        want2 = "ok"
    except ProtocolError:
        want2 = "err"
    assert driver.ask("D " + data2.hex()).split()[0] == want2


def _py_verdict(data: bytes) -> str:
    from ferhal.protocol import ProtocolError, decode

    try:
        decode(data)
    except ProtocolError:
        return "err"
    return "ok"


EXPR = "a6000101070200036465737239"  # {0: 1, 1: 7, 2: 0, 3: "esr9", ...} with two more pairs to come
EDGE_CASES = {
    # nested maps under an unknown key (64): duplicate keys by value, as the Python codec sees them
    "nested-dup-int": "0a011840a2010001 00",
    "nested-dup-int-nonshortest": "0a011840a20100180100",
    "nested-int-float-equal": "0a011840a20100f93c0000",
    "nested-true-one": "0a011840a2f5000100",
    "nested-false-negzero": "0a011840a2f400f9800000",
    "nested-null-undefined": "0a011840a2f600f700",
    "nested-dup-text": "0a011840a261610061610000"[:-2],
    "nested-dup-bytes": "0a011840a241000041000000"[:-2],
    "nested-text-vs-bytes": "0a011840a26161004161" + "00",
    "nested-nan-nan": "0a011840a2f97e0000f97e0000",
    "nested-neg-one-vs-zero": "0a011840a220000000",
    "nested-half-single-same": "0a011840a2f93e0000fa3fc0000000",
    "nested-double-two-to-64": "0a011840a2fb43f0000000000000001bffffffffffffffff00",
    "nested-minus-two-to-64": "0a011840a2fbc3f0000000000000003bffffffffffffffff00",
    # reals just outside their range before rounding (they would round into it)
    "confidence-double-1+ulp": "0a010bfb3ff0000000000001",
    "confidence-single-1+ulp": "0a010bfa3f800001",
    "valence-double-minus-1-ulp": "0a010efbbff0000000000001",
    "arousal-double-tiny-negative": "0a010ffb8000000000000001",
    "confidence-double-tiny": "0a010bfb0000000000000001",
    "confidence-negative-zero": "0a010bf98000",
    # simple values
    "simple-31-two-byte": "0a011840f81f",
    "simple-32-two-byte": "0a011840f820",
    "simple-19": "0a011840f3",
    "reserved-ai-28": "0a011840fc",
    "float-key-top": "0a01f93c0000",
}


@pytest.mark.parametrize("name", list(EDGE_CASES))
def test_edge_cases_get_pythons_verdict(driver, name) -> None:
    data = bytes.fromhex(EXPR + EDGE_CASES[name].replace(" ", ""))
    assert driver.ask("D " + data.hex()).split()[0] == _py_verdict(data), name
