"""Pure rules from model outputs to ferhal's 8 categories: label mapping, votes, plurality, mean affect."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ferhal.protocol.categories import Expression

from .metadata import ModelInfo

N_CATEGORIES = len(Expression)


def softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Numerically stable softmax."""
    e = np.exp(x - x.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


def category_matrix(info: ModelInfo) -> np.ndarray:
    """(K, 8) 0/1 matrix that sums each model label's score into its ferhal category."""
    m = np.zeros((len(info.labels), N_CATEGORIES), dtype=np.float32)
    for k, cat in enumerate(info.categories):
        m[k, int(cat)] = 1.0
    return m


def votes(per_head: np.ndarray) -> np.ndarray:
    """Vote counts c(f) (8,) from per-head category scores (H, 8): each head votes its argmax."""
    return np.bincount(per_head.argmax(axis=1), minlength=N_CATEGORIES)[:N_CATEGORIES]


def plurality(counts: np.ndarray) -> Expression:
    """The category with the most votes; ties go to the lower index."""
    return Expression(int(np.argmax(counts)))


def mean_affect(affect: np.ndarray, info: ModelInfo) -> tuple[float | None, float | None]:
    """(valence, arousal) averaged over heads: valence clipped to [-1, 1]; arousal mapped by
    ``ferhal.arousal`` (ESR-9: (a+1)/2) and clipped to [0, 1] per head before the mean."""
    valence = arousal = None
    amap = info.arousal_map()
    for j, name in enumerate(info.affect_labels):
        col = affect[:, j].astype(np.float64)
        if name == "valence":
            valence = float(np.clip(col, -1.0, 1.0).mean())
        else:
            arousal = float(np.clip(amap(col), 0.0, 1.0).mean())
    return valence, arousal


@dataclass(frozen=True)
class Decision:
    """One face's outcome from raw model outputs."""

    category: Expression
    confidence: float
    scores: tuple[float, ...]
    votes: tuple[int, ...] | None
    valence: float | None
    arousal: float | None


def decide(scores: np.ndarray, affect: np.ndarray | None, info: ModelInfo, matrix: np.ndarray) -> Decision:
    """From one face's outputs (heads, K) [and (heads, A)] to category, confidence, 8 scores, votes, affect.

    One head: the category is the argmax of the mapped scores, confidence its score. Several heads:
    the plurality of the heads' votes, confidence the share of heads that voted for it, scores the
    mean of the heads' mapped probabilities.
    """
    probs = softmax(scores, axis=-1) if info.scores_kind == "logits" else scores
    per_head = probs @ matrix  # (heads, 8)
    mean = per_head.mean(axis=0)
    if info.heads > 1:
        counts = votes(per_head)
        cat = plurality(counts)
        conf = float(counts[int(cat)]) / info.heads
        vote_t: tuple[int, ...] | None = tuple(int(c) for c in counts)
    else:
        cat = Expression(int(np.argmax(mean)))
        conf = float(mean[int(cat)])
        vote_t = None
    valence = arousal = None
    if affect is not None:
        valence, arousal = mean_affect(affect, info)
    return Decision(
        cat,
        min(max(conf, 0.0), 1.0),
        tuple(float(min(max(s, 0.0), 1.0)) for s in mean),
        vote_t,
        valence,
        arousal,
    )
