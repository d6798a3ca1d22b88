"""The C codec checks keys 19, 24 and 25 like the Python codec but keeps no fields for them (docs/PROTOCOL.md §1)."""

from __future__ import annotations

import cbor2
import pytest

from ferhal.protocol import ProtocolError, decode
from ferhal.protocol.testvectors import from_plain, load

EXTENSIONS = load("extensions.json")


@pytest.mark.parametrize("vec", EXTENSIONS, ids=[v["name"] for v in EXTENSIONS])
def test_c_decoder_reads_the_rest_of_a_shown_message(driver, to_fields, vec) -> None:
    assert driver.ask("D " + vec["hex"]) == "ok " + to_fields(from_plain(vec["older"]))


@pytest.mark.parametrize(
    "key, value, rule",
    [(19, 7, "wrong-type"), (19, [1], "wrong-type"), (19, [], "out-of-range"), (19, ["x" * 65], "out-of-range"),
     (19, [f"L{i:02X}" for i in range(17)], "out-of-range"), (24, ["FaceLeds"], "wrong-type"),
     (24, {"FaceLeds": "red"}, "wrong-type"), (24, {"FaceLeds": 0x1000000}, "out-of-range"),
     (24, {"": 1}, "out-of-range"), (24, {}, "out-of-range"), (25, "now", "wrong-type"), (25, -1, "wrong-type")],
)
def test_c_decoder_refuses_what_python_refuses_under_the_shown_keys(driver, key, value, rule) -> None:
    data = cbor2.dumps({0: 1, 1: 0, 2: 0, 3: "icub", 10: 1, key: value}, canonical=True)
    with pytest.raises(ProtocolError):
        decode(data)
    assert driver.ask("D " + data.hex()) == "err " + rule
