"""The Python decoder against hostile messages (issue 18 item 4): unknown values are checked without being
built, so a 16 MiB message costs no more than its input; the skipper rejects exactly what the reader does."""

from __future__ import annotations

import json
import subprocess
import sys

import cbor2
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ferhal.protocol import Kind, ProtocolError, decode
from ferhal.protocol.cbor import parse_item, skip_item

MIB = 1 << 20
FAST = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_STATUS = {0: 3, 1: 0, 2: 0, 3: "x", 30: 1}


def _with(extra: dict) -> bytes:
    return cbor2.dumps({**_STATUS, **extra})


# --------------------------------------------------------------------------- memory, in a fresh process

_GROWTH = r"""
import json, sys
from ferhal.protocol import decode, ProtocolError
def status(key):
    with open("/proc/self/status") as f:
        return int(next(ln for ln in f if ln.startswith(key + ":")).split()[1])
data = open(sys.argv[1], "rb").read()
rss = status("VmRSS")
with open("/proc/self/clear_refs", "w") as f:  # Linux: reset VmHWM to now
    f.write("5")
try:
    kind = str(decode(data).kind)
except ProtocolError as exc:
    kind = "error: " + str(exc)
print(json.dumps({"kind": kind, "growth_kib": status("VmHWM") - rss, "size": len(data)}))
"""


def _decode_growth(tmp_path, data: bytes) -> dict:
    path = tmp_path / "msg.cbor"
    path.write_bytes(data)
    out = subprocess.run([sys.executable, "-c", _GROWTH, str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


def _array_message(key: int, n: int) -> bytes:
    """A status with key ``key`` holding an array of ``n`` zeros (n bytes of input, n objects if built)."""
    head = cbor2.dumps({**_STATUS})
    return bytes((head[0] + 1,)) + head[1:] + cbor2.dumps(key) + b"\x9a" + n.to_bytes(4, "big") + b"\x00" * n


@pytest.mark.parametrize(
    "name, data",
    [
        ("16 MiB array of small ints", _array_message(99, 16 * MIB)),
        ("16 MiB array of two-byte ints", _with({99: [24] * (8 * MIB)})),
        ("16 MiB byte string", _with({99: b"\0" * (16 * MIB)})),
        ("16 MiB text string", _with({99: "é" * (8 * MIB)})),
        ("16 MiB of short non-ASCII texts", _with({99: ["é"] * (6 * MIB)})),
    ],
)
def test_an_unknown_value_of_16_mib_is_skipped_without_building_it(tmp_path, name, data):
    assert len(data) >= 16 * MIB
    result = _decode_growth(tmp_path, data)
    assert result["kind"] == str(Kind.STATUS), result
    # README: decoding allocates no more than a fraction of its input beyond the message itself
    assert result["growth_kib"] < 4 * 1024, (name, result)


def test_an_oversized_array_in_a_known_field_is_refused_without_building_it(tmp_path):
    expression = cbor2.dumps({0: 1, 1: 0, 2: 0, 3: "x", 10: 1})
    data = bytes((expression[0] + 1,)) + expression[1:] + b"\x0c\x9a" + (16 * MIB).to_bytes(4, "big")
    data += b"\x00" * (16 * MIB)
    result = _decode_growth(tmp_path, data)
    assert result["kind"].startswith("error: key 12 (votes)"), result
    assert result["growth_kib"] < 4 * 1024, result
    # the same key means nothing in a status message: there it is an unknown key, skipped
    assert _decode_growth(tmp_path, _array_message(12, 16 * MIB))["kind"] == str(Kind.STATUS)


# --------------------------------------------------------------------------- the skipper agrees with the reader

scalars = (
    st.integers(-(2**64), 2**64 - 1)
    | st.floats(allow_nan=False)
    | st.text(max_size=30)
    | st.binary(max_size=30)
    | st.booleans()
    | st.none()
)
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=12) | st.dictionaries(scalars, inner, max_size=6),
    max_leaves=40,
)


def _outcome(fn, buf: bytes):
    try:
        result = fn(buf, 0, len(buf), 1)
    except ProtocolError as exc:
        return ("error", str(exc))
    return ("end", result[1] if isinstance(result, tuple) else result)


@FAST
@given(values, st.data())
def test_skip_item_accepts_and_rejects_exactly_what_parse_item_does(value, data):
    buf = cbor2.dumps(value)
    assert _outcome(skip_item, buf) == _outcome(parse_item, buf)
    # and on corrupted versions of it: flipped, cut and extended bytes
    i = data.draw(st.integers(0, len(buf) - 1))
    b = data.draw(st.integers(0, 255))
    for mutant in (buf[:i] + bytes((b,)) + buf[i + 1 :], buf[:i], buf + bytes((b,)), bytes((b,)) + buf):
        assert _outcome(skip_item, mutant) == _outcome(parse_item, mutant), mutant.hex()


@FAST
@given(st.binary(max_size=64))
def test_skip_item_agrees_with_parse_item_on_random_bytes(buf):
    assert _outcome(skip_item, buf) == _outcome(parse_item, buf)


def test_unknown_values_are_still_checked():
    bad = {
        "a tag": _with({99: cbor2.CBORTag(1, 0)}),
        "invalid UTF-8 in a long text": _with({99: "a" * 70000})[:-3] + b"\xff\xfe\xfd",
        "nesting three deep": _with({99: [[1]]}),
        "a truncated array": _with({99: [1, 2, 3]})[:-1],
        "a two-byte simple value below 32": _with({99: [1]})[:-1] + b"\xf8\x10",
    }
    bad["a duplicate key in a nested map"] = b"\xa6" + cbor2.dumps(_STATUS)[1:] + bytes.fromhex("1863a201010102")
    for name, data in bad.items():
        with pytest.raises(ProtocolError):
            decode(data)
            pytest.fail(f"{name}: accepted")


def test_a_long_unknown_text_of_valid_utf8_is_accepted():
    assert decode(_with({99: "é" * 70000, 100: "ü" * 3})).kind is Kind.STATUS
