"""Decode work in the C codec is linear in the input: counted in steps (item heads read and key
comparisons, -DFERHAL_COUNT_STEPS), never timed. docs/PROTOCOL.md bounds unknown keys and nested pairs at 32."""

from __future__ import annotations

from collections.abc import Callable

import cbor2
import pytest

from ferhal.protocol import ProtocolError, decode
from ferhal.protocol.testvectors import load

#: docs/PROTOCOL.md: at most 32 unknown keys per message and 32 pairs per nested map; each nested map
#: then costs at most 32 * 31 / 2 key comparisons, so no input may cost more than this per byte.
STEPS_PER_BYTE = 32
HEAD = {0: 1, 1: 7, 2: 0, 3: "esr9", 10: 1}


@pytest.fixture()
def steps(steps_driver) -> Callable[[bytes], tuple[str, int]]:  # type: ignore[no-untyped-def]
    """decode work: data -> (rule, steps)."""

    def ask(data: bytes) -> tuple[str, int]:
        answer = steps_driver.ask("C " + data.hex()).split()
        assert answer[0] == "steps", answer
        return answer[1], int(answer[2])

    return ask


def worst_accepted(n_unknown: int, nested_pairs: int, *, text_keys: bool = False) -> bytes:
    """A message the bounds still accept: n_unknown unknown keys, each holding a map of nested_pairs pairs."""
    inner = {(f"k{k:05d}" if text_keys else k): 0 for k in range(nested_pairs)}
    return cbor2.dumps({**HEAD, **{1000 + k: inner for k in range(n_unknown)}}, canonical=True)


def test_issue_18_bomb_is_refused_with_little_work(steps) -> None:  # type: ignore[no-untyped-def]
    vec = next(v for v in load("invalid.json") if v["name"] == "quadratic-bomb")
    data = bytes.fromhex(vec["hex"])
    rule, n = steps(data)
    assert rule == "too-many-unknown-keys"
    assert n <= 64, n  # refused at the nested map's head, after the first few keys


@pytest.mark.parametrize("text_keys", [False, True], ids=["uint-keys", "text-keys"])
@pytest.mark.parametrize("n_unknown", [1, 8, 32])
def test_worst_case_accepted_messages_cost_linear_work(steps, n_unknown: int, text_keys: bool) -> None:  # type: ignore[no-untyped-def]
    data = worst_accepted(n_unknown, 32, text_keys=text_keys)
    decode(data)  # the Python codec accepts it too
    rule, n = steps(data)
    assert rule == "ok"
    assert n <= STEPS_PER_BYTE * len(data), (n, len(data))


def test_one_more_unknown_key_or_pair_is_refused_by_both_codecs(steps) -> None:  # type: ignore[no-untyped-def]
    for data in (worst_accepted(33, 1), worst_accepted(1, 33)):
        with pytest.raises(ProtocolError, match="too many unknown keys"):
            decode(data)
        assert steps(data)[0] == "too-many-unknown-keys"


def test_many_flat_unknown_keys_cost_linear_work(steps) -> None:  # type: ignore[no-untyped-def]
    """32 unknown keys at the top level: each is checked against the earlier ones (at most 31)."""
    data = cbor2.dumps({**HEAD, **{1 << 40 | k: "x" * 40 for k in range(32)}}, canonical=True)
    rule, n = steps(data)
    assert rule == "ok"
    assert n <= STEPS_PER_BYTE * len(data)
    # and a long message of known keys only is a handful of steps per item
    rule, n = steps(cbor2.dumps({**HEAD, 13: [0.5] * 8, 12: list(range(8)), 16: [1, 2, 3, 4]}, canonical=True))
    assert rule == "ok" and n <= 200, n
