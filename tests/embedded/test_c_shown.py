"""The C codec predates keys 19, 24 and 25: it skips them and reads the rest (PROTOCOL.md §1, what a robot shows)."""

from __future__ import annotations

import pytest

from ferhal.protocol.testvectors import from_plain, load

EXTENSIONS = load("extensions.json")


@pytest.mark.parametrize("vec", EXTENSIONS, ids=[v["name"] for v in EXTENSIONS])
def test_c_decoder_skips_the_shown_keys(driver, to_fields, vec) -> None:
    assert driver.ask("D " + vec["hex"]) == "ok " + to_fields(from_plain(vec["older"]))
