"""The ensemble vote and temporal smoothing rules (docs/HARDWARE.md §1, §4) on hand-made inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ferhal import ConfigError, Expression
from ferhal.fer.descriptor import load_descriptor
from ferhal.fer.ensemble import category_matrix, decide, plurality, votes
from ferhal.fer.metadata import ModelInfo
from ferhal.fer.scaling import parse_affine
from ferhal.fer.smoothing import ModeFilter

E = Expression
ESR = load_descriptor("esr9", scores="logits", affect="affect", heads=3)


def _logits(*cats: Expression) -> np.ndarray:
    """One row of logits per head, each head strongly for one category."""
    out = np.zeros((len(cats), 8), np.float32)
    for i, c in enumerate(cats):
        out[i, int(c)] = 5.0
    return out


def test_votes_count_each_heads_argmax():
    counts = votes(_logits(E.HAPPY, E.SAD, E.HAPPY))
    assert counts.tolist() == [0, 2, 1, 0, 0, 0, 0, 0]
    assert plurality(counts) == E.HAPPY


def test_plurality_ties_go_to_the_lower_index():
    assert plurality(np.array([0, 0, 0, 0, 0, 0, 3, 3])) == E.ANGER
    assert plurality(np.array([2, 0, 0, 0, 0, 0, 2, 0])) == E.NEUTRAL
    assert plurality(np.array([0, 0, 4, 4, 1, 0, 0, 0])) == E.SAD


def test_decide_for_an_ensemble():
    scores = _logits(E.ANGER, E.SURPRISE, E.ANGER)
    affect = np.array([[-2.0, -1.0], [0.5, 0.0], [0.5, 3.0]], np.float32)  # (valence, arousal) per head
    d = decide(scores, affect, ESR, category_matrix(ESR))
    assert d.category == E.ANGER
    assert d.votes == (0, 0, 0, 1, 0, 0, 2, 0)
    assert d.confidence == pytest.approx(2 / 3)
    # valence clipped to [-1, 1] per head then averaged: (-1 + 0.5 + 0.5) / 3
    assert d.valence == pytest.approx(0.0)
    # arousal (a+1)/2 per head, clipped to [0, 1]: (0 + 0.5 + 1) / 3
    assert d.arousal == pytest.approx(0.5)
    assert sum(d.scores) == pytest.approx(1.0, abs=1e-5)


def test_decide_tie_between_heads():
    two = load_descriptor("esr9", scores="logits", heads=2)
    d = decide(_logits(E.DISGUST, E.FEAR), None, two, category_matrix(two))
    assert d.category == E.FEAR  # 1 vote each for fear (4) and disgust (5): the lower index wins


def test_single_head_maps_labels_onto_categories():
    info = load_descriptor("mini_xception", scores="scores")
    probs = np.array([[0.05, 0.05, 0.1, 0.6, 0.1, 0.05, 0.05]], np.float32)  # angry..neutral
    d = decide(probs, None, info, category_matrix(info))
    assert d.category == E.HAPPY and d.confidence == pytest.approx(0.6)
    assert d.scores[E.ANGER] == pytest.approx(0.05) and d.scores[E.CONTEMPT] == 0.0
    assert d.votes is None


def _run(f: ModeFilter, seq: list[Expression]) -> list[Expression]:
    return [f.update(c) for c in seq]


def test_mode_needs_three_of_six():
    H, N = E.HAPPY, E.NEUTRAL
    assert _run(ModeFilter(), [H, H, H, H]) == [N, N, H, H]


def test_mode_below_minimum_falls_back_to_neutral():
    H, S, A, N = E.HAPPY, E.SAD, E.ANGER, E.NEUTRAL
    assert _run(ModeFilter(), [H, H, S, S, A, A]) == [N] * 6


def test_mode_forgets_beyond_the_window():
    H, S = E.HAPPY, E.SAD
    f = ModeFilter()
    out = _run(f, [H, H, H, S, S, S, S])
    assert out[5] == H  # [H H H S S S]: a 3-3 tie goes to the lower index
    assert out[6] == S  # [H H S S S S]
    assert len(f) == 6


def test_mode_settings_are_configurable():
    f = ModeFilter(n=3, min_count=2, fallback=E.SAD)
    assert _run(f, [E.HAPPY, E.ANGER, E.ANGER, E.HAPPY, E.FEAR]) == [E.SAD, E.SAD, E.ANGER, E.ANGER, E.SAD]
    f.reset()
    assert f.value == E.SAD and len(f) == 0


@pytest.mark.parametrize("kw", [{"n": 0}, {"n": 6, "min_count": 7}, {"min_count": 0}])
def test_bad_smoothing_settings(kw):
    with pytest.raises(ConfigError):
        ModeFilter(**kw)


@given(a=st.floats(0.001, 100), b=st.floats(-100, 100), x=st.floats(0, 255))
def test_scale_formulas_read_as_affine(a, b, x):
    f = parse_affine(f"(x*{a!r})+{b!r}")
    assert f(x) == pytest.approx(a * x + b, rel=1e-9, abs=1e-9)
    g = parse_affine(f"({b!r}+x/{1 / a!r})*1")
    assert g(x) == pytest.approx(a * x + b, rel=1e-9, abs=1e-6)


def test_metadata_round_trips_through_props():
    info = load_descriptor("esr9", scores="logits", affect="affect", heads=9)
    assert ModelInfo.from_props(info.to_props()) == info
