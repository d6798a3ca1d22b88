"""FER maths at the edges: softmax with large logits, smoothing ties with the higher index seen first,
scaling formulas with literal answers (docs/HARDWARE.md §1 and §4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ferhal import ConfigError, Expression, ModelError
from ferhal.fer.descriptor import load_descriptor
from ferhal.fer.ensemble import category_matrix, decide, mean_affect, plurality, softmax, votes
from ferhal.fer.scaling import Affine, parse_affine
from ferhal.fer.smoothing import ModeFilter

E = Expression


@pytest.mark.parametrize("big", [1000.0, 1e4, 88.8, 710.0])
def test_softmax_of_large_logits_is_finite_and_exact(big: float) -> None:
    x = np.array([[big, big - math.log(3.0), -big]], dtype=np.float64)
    p = softmax(x)
    assert np.isfinite(p).all()
    # e^0 : e^-ln3 : ~0  ->  3/4, 1/4, 0
    assert p[0, 0] == pytest.approx(0.75, abs=1e-12) and p[0, 1] == pytest.approx(0.25, abs=1e-12)
    assert p[0, 2] == pytest.approx(0.0, abs=1e-12)


def test_softmax_float32_large_logits_do_not_overflow() -> None:
    x = np.full((2, 8), 500.0, dtype=np.float32)
    x[1, 3] = 600.0
    p = softmax(x, axis=-1)
    assert np.isfinite(p).all()
    assert p[0].tolist() == pytest.approx([0.125] * 8)
    assert p[1, 3] == pytest.approx(1.0) and p.sum(axis=1).tolist() == pytest.approx([1.0, 1.0])


def test_softmax_is_per_row_along_the_axis() -> None:
    x = np.array([[0.0, 0.0], [1000.0, 0.0]])
    p = softmax(x, axis=-1)
    assert p[0].tolist() == pytest.approx([0.5, 0.5]) and p[1].tolist() == pytest.approx([1.0, 0.0])
    assert softmax(x, axis=0)[:, 1].tolist() == pytest.approx([0.5, 0.5])


def test_decide_with_large_logits_single_head() -> None:
    info = load_descriptor("esr9", scores="logits", heads=1)
    logits = np.full((1, len(info.labels)), -800.0, np.float32)
    logits[0, int(E.SURPRISE)] = 900.0
    d = decide(logits, None, info, category_matrix(info))
    assert d.category == E.SURPRISE and d.confidence == pytest.approx(1.0)
    assert all(math.isfinite(s) for s in d.scores)


def _run(f: ModeFilter, seq: list[Expression]) -> list[Expression]:
    return [f.update(c) for c in seq]


def test_a_smoothing_tie_goes_to_the_lower_index_even_when_the_higher_was_seen_first() -> None:
    S, H = E.SAD, E.HAPPY  # 2 and 1
    assert _run(ModeFilter(), [S, S, S, H, H, H])[-1] == H
    A, N = E.ANGER, E.NEUTRAL  # 6 and 0
    assert ModeFilter(n=4, min_count=2).update(A) == N  # one vote is below min_count: the fallback
    f = ModeFilter(n=4, min_count=2, fallback=E.CONTEMPT)
    assert _run(f, [A, A, N, N]) == [E.CONTEMPT, A, A, N]


def test_min_count_is_inclusive() -> None:
    f = ModeFilter(n=6, min_count=3)
    assert _run(f, [E.FEAR, E.FEAR, E.FEAR]) == [E.NEUTRAL, E.NEUTRAL, E.FEAR]
    assert ModeFilter(n=1, min_count=1).update("disgust") == E.DISGUST


def test_empty_filter_gives_the_fallback_and_bad_settings_say_why() -> None:
    assert ModeFilter(fallback=E.SAD).value == E.SAD
    with pytest.raises(ConfigError, match=r"^smoothing window n=0: must be >= 1$"):
        ModeFilter(n=0)
    with pytest.raises(ConfigError, match=r"^smoothing min_count=7: must be 1..n \(6\)$"):
        ModeFilter(n=6, min_count=7)
    ModeFilter(n=6, min_count=6)  # min_count == n is allowed


def test_ensemble_ties_with_the_higher_index_voted_first() -> None:
    three = load_descriptor("esr9", scores="logits", heads=4)
    logits = np.zeros((4, len(three.labels)), np.float32)
    for head, cat in enumerate([E.CONTEMPT, E.CONTEMPT, E.SURPRISE, E.SURPRISE]):
        logits[head, int(cat)] = 1000.0
    counts = votes(logits @ category_matrix(three))
    assert counts.tolist() == [0, 0, 0, 2, 0, 0, 0, 2]
    assert plurality(counts) == E.SURPRISE
    d = decide(logits, None, three, category_matrix(three))
    assert d.category == E.SURPRISE and d.confidence == pytest.approx(0.5)
    assert d.votes == (0, 0, 0, 2, 0, 0, 0, 2)


def test_affect_means_clip_per_head() -> None:
    info = load_descriptor("esr9", scores="logits", affect="affect", heads=2)
    # valence: clip(3)=1, clip(-0.5)=-0.5 -> 0.25; arousal (a+1)/2: (5+1)/2 -> clip 1, (-1+1)/2 = 0 -> 0.5
    v, a = mean_affect(np.array([[3.0, 5.0], [-0.5, -1.0]]), info)
    assert v == pytest.approx(0.25) and a == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("text", "a", "b"),
    [
        ("x/255", 1 / 255, 0.0),
        ("(x/255-0.5)*2", 2 / 255, -1.0),
        ("x", 1.0, 0.0),
        ("-x", -1.0, 0.0),
        ("+x*2", 2.0, 0.0),
        ("2*x+1", 2.0, 1.0),
        ("1-x", -1.0, 1.0),
        ("x-1", 1.0, -1.0),
        ("(x - 127.5) / 127.5", 1 / 127.5, -1.0),
        ("x*0.5*4", 2.0, 0.0),
        ("3*(x+1)", 3.0, 3.0),
        ("(x+1)*3", 3.0, 3.0),
        ("1e2*x", 100.0, 0.0),
        (".5*x", 0.5, 0.0),
    ],
)
def test_formulas_reduce_to_their_affine_map(text: str, a: float, b: float) -> None:
    f = parse_affine(text)
    assert (f.a, f.b) == (pytest.approx(a, rel=1e-12), pytest.approx(b, abs=1e-12))
    assert f(255.0) == pytest.approx(a * 255 + b)


def test_affine_applies_to_arrays() -> None:
    assert Affine(2.0, 0.0)(np.array([1.0, 2.0])).tolist() == [2.0, 4.0]
    assert Affine(1 / 255, -0.5)(np.array([0.0, 255.0])).tolist() == pytest.approx([-0.5, 0.5])


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("x*x", "x*x is not affine"),
        ("1/x", "division by an expression in x is not affine"),
        ("x/0", "division by zero"),
        ("2+3", "the formula does not depend on x"),
        ("x-x", "the formula does not depend on x"),
        ("(x+1", "formula ends too early"),
        ("x)", "unexpected ')'"),
        ("x ** 2", "unexpected '*'"),
        ("x/255;", "unexpected character ';'"),
        ("", "must be a formula in x such as 'x/255'"),
        ("   ", "must be a formula in x such as 'x/255'"),
        ("x+", "formula ends too early"),
    ],
)
def test_bad_formulas_say_why(text: str, says: str) -> None:
    with pytest.raises(ModelError) as info:
        parse_affine(text)
    assert str(info.value).startswith(f"scale={text!r}: ")
    assert says in str(info.value)


def test_two_heads_are_an_ensemble_not_one_model() -> None:
    two = load_descriptor("esr9", scores="logits", heads=2)
    logits = np.zeros((2, len(two.labels)), np.float32)
    logits[0, int(E.HAPPY)] = 50.0
    logits[1, int(E.HAPPY)] = 1.0  # a weak vote for Happy still counts as one full vote
    d = decide(logits, None, two, category_matrix(two))
    assert d.category == E.HAPPY and d.confidence == pytest.approx(1.0)  # 2 of 2 heads
    assert d.votes == (0, 2, 0, 0, 0, 0, 0, 0)


def test_decisions_and_affine_maps_are_immutable_values() -> None:
    import dataclasses

    with pytest.raises(dataclasses.FrozenInstanceError):
        parse_affine("x/255").a = 1.0  # type: ignore[misc]
    info = load_descriptor("esr9", scores="logits", heads=1)
    d = decide(np.zeros((1, len(info.labels)), np.float32), None, info, category_matrix(info))
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.category = E.SAD  # type: ignore[misc]
    assert hash(parse_affine("x/255")) == hash(Affine(1 / 255, 0.0))
