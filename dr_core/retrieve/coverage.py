"""The coverage-aware library: greedily fill the plan's missing skill tokens (paper, Sec. 3.3.2).

w_t      = (log((N + 1) / (df_t + 1)) + 1) ** beta               (natural log)
G        = T(S_hat) minus the union of T(d) over the dynamic demos
Score(d) = sum of w_t over d's useful tokens / (1 + gamma * |S_d|)

The paper's Score sums over T(d) minus C (every token not covered yet), while its Algorithm 1
stops once G is empty, i.e. it is trying to fill G. Summing over all uncovered tokens rewards a
demo for skills the plan never asked for, so by default (``gap_only=True``) only tokens still in
G count; ``gap_only=False`` is the formula as printed.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dr_core.exceptions import RetrievalError
from dr_core.retrieve.tokens import SkillSeq, TokenIndex, sorted_tokens


def idf_weights(token_sets: Sequence[Iterable[str]], beta: float = 0.5) -> dict[str, float]:
    """w_t for every token that appears in ``token_sets`` (one set per library demo)."""
    n = len(token_sets)
    df: dict[str, int] = {}
    for toks in token_sets:
        for t in set(toks):
            df[t] = df.get(t, 0) + 1
    return {t: idf_weight(d, n, beta) for t, d in df.items()}


def idf_weight(df: int, n: int, beta: float = 0.5) -> float:
    return (math.log((n + 1) / (df + 1)) + 1.0) ** beta


@dataclass(frozen=True)
class CoveragePick:
    """One pick of the greedy: the demo's library position, its Score(d) and the gap tokens it
    filled."""

    index: int
    score: float
    new_tokens: tuple[str, ...]


def greedy_coverage(
    index: TokenIndex,
    weights: Mapping[str, float],
    gap: Collection[str],
    covered: Collection[str],
    available: np.ndarray,
    *,
    k_cov: int,
    gamma: float,
    gap_only: bool = True,
) -> tuple[list[CoveragePick], set[str]]:
    """The coverage-aware library D_cov, vectorised over a whole library; returns the picks in
    order and the gap left after them.

    ``available`` (N,) bool marks the demos that may be picked (not excluded, not already in
    D_dyn). After each pick the covered set grows by T(d*) and the gap shrinks; the loop stops
    after ``k_cov`` picks, when the gap is empty, or when no demo adds anything. Ties go to the
    earlier demo in library order. Tokens without an IDF weight (absent from the library) add
    nothing.
    """
    g, c = set(gap), set(covered)
    mask = np.array(available, dtype=bool, copy=True)
    lengths = 1.0 + gamma * index.lengths
    picks: list[CoveragePick] = []
    while len(picks) < k_cov and g:
        useful = g if gap_only else set(weights) - c
        gain = np.zeros(len(index))
        for t in useful:
            if t in weights:
                gain += weights[t] * index.column(t)
        score = np.where(mask, gain / lengths, 0.0)
        best = int(np.argmax(score))  # first maximum: ties go to library order
        if score[best] <= 0.0:
            break  # no demo adds anything
        toks = index.tokens_of(best)
        picks.append(CoveragePick(index=best, score=float(score[best]), new_tokens=sorted_tokens(toks & g)))
        mask[best] = False
        c |= toks
        g -= toks
    return picks, g


def select_coverage(
    gap: Collection[str],
    covered: Collection[str],
    candidates: Sequence[SkillSeq],
    weights: Mapping[str, float],
    k_cov: int = 3,
    gamma: float = 0.03,
    gap_only: bool = True,
    exclude: Collection[int] = (),
) -> list[int]:
    """:func:`greedy_coverage` over a list of skill sequences: indices into ``candidates``, in
    pick order; demos in ``exclude`` are never picked. Every token that could score needs a
    weight from :func:`idf_weights` over the same library."""
    if k_cov < 0 or gamma < 0:
        raise RetrievalError(f"k_cov and gamma must be >= 0, got k_cov={k_cov}, gamma={gamma}")
    index = TokenIndex(candidates)
    g, c = set(gap), set(covered)
    scoring = set(index.tokens) & g if gap_only else set(index.tokens) - c
    missing = sorted(scoring - set(weights))
    if missing:
        raise RetrievalError(
            f"no IDF weight for token {missing[0]!r}; compute weights with idf_weights() over the "
            "same library the candidates come from"
        )
    available = np.ones(len(index), dtype=bool)
    available[[i for i in exclude if 0 <= i < len(index)]] = False
    picks, _ = greedy_coverage(index, weights, g, c, available, k_cov=k_cov, gamma=gamma, gap_only=gap_only)
    return [p.index for p in picks]
