"""The dynamic library: rank demos by fused visual and plan similarity (paper, Sec. 3.3.1).

s_i^plan = lam * J(V(S_hat), V(S_i)) + (1 - lam) * J(B(S_hat), B(S_i))
s_i^vis  = f^q . f_i, with L2-normalised global image features
s_i      = alpha * minmax(s^vis)_i + (1 - alpha) * s_i^plan
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dr_core.exceptions import RetrievalError
from dr_core.retrieve.tokens import SkillSeq, verb_bigrams, verb_set


def jaccard(a: set, b: set) -> float:
    """|a & b| / |a | b|; the Jaccard of two empty sets is 0 (nothing to match)."""
    union = len(a | b)
    return len(a & b) / union if union else 0.0


def plan_similarity(plan: SkillSeq, demo_skills: SkillSeq, lam: float = 0.7) -> float:
    """s_plan between a predicted plan and one demo's skill labels (labels or their text)."""
    return lam * jaccard(verb_set(plan), verb_set(demo_skills)) + (1.0 - lam) * jaccard(
        verb_bigrams(plan), verb_bigrams(demo_skills)
    )


def l2_normalize(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Unit-length rows; an all-zero row stays zero instead of becoming NaN."""
    x = np.asarray(x, dtype=np.float32)
    n = np.linalg.norm(x, axis=axis, keepdims=True)
    return np.divide(x, n, out=np.zeros_like(x), where=n > 0)


def visual_similarity(features: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Cosine similarity of the query feature to each row of ``features``, shape (N,)."""
    f = np.asarray(features)
    q = np.asarray(query).reshape(-1)
    if f.ndim != 2 or f.shape[1] != q.shape[0]:
        raise RetrievalError(
            f"library features have shape {f.shape} but the query feature has {q.shape[0]} "
            "dimensions; both must come from the same visual encoder"
        )
    return l2_normalize(f) @ l2_normalize(q)


def minmax_normalize(x: np.ndarray) -> np.ndarray:
    """(x - min) / (max - min) over the pool; all zeros when max == min (no visual signal)."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return x
    lo, hi = float(x.min()), float(x.max())
    if hi == lo:
        return np.zeros_like(x)
    return (x - lo) / (hi - lo)


def fuse_scores(visual: np.ndarray, plan: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """s = alpha * minmax(visual) + (1 - alpha) * plan over one candidate pool.

    ``visual`` is the raw cosine similarity of the pool; it is min-max normalised here (an
    already normalised input comes back unchanged).
    """
    v = np.asarray(visual, dtype=np.float64)
    p = np.asarray(plan, dtype=np.float64)
    if v.shape != p.shape:
        raise RetrievalError(f"visual and plan scores differ in shape: {v.shape} vs {p.shape}")
    return alpha * minmax_normalize(v) + (1.0 - alpha) * p


def top_k(scores: np.ndarray, k: int, pool: Sequence[int] | np.ndarray | None = None) -> np.ndarray:
    """Indices of the k best scores, best first; ties go to the earlier demo (library order)."""
    idx = np.arange(len(scores)) if pool is None else np.asarray(pool, dtype=np.int64)
    if k <= 0 or idx.size == 0:
        return np.zeros(0, dtype=np.int64)
    s = np.asarray(scores)[idx]
    if k < idx.size:
        # argpartition keeps it O(N); the cut-off value decides which ties are kept.
        kth = np.partition(-s, k - 1)[k - 1]
        keep = np.flatnonzero(-s <= kth)
        idx, s = idx[keep], s[keep]
    order = np.lexsort((idx, -s))[:k]
    return idx[order]
