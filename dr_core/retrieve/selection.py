"""Demo selection shared by every predictor: the paper's component ablation switches.

- ``random``: a seeded random draw of k_sim + k_cov demos (the baseline; X-ICM uses seed 42);
- ``dynamic``: the dynamic library alone, k_sim + k_cov demos by fused score;
- ``dual``: the dynamic library (k_sim) plus the coverage-aware library (k_cov).

Every selection returns a full :class:`RetrievalResult`, so a random draw's demos also carry
their visual, plan and fused scores for comparison.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dr_core.exceptions import RetrievalError
from dr_core.retrieve import DualLibraryRetriever, RetrievalResult

RANDOM_SEED = 42  # X-ICM's seed of the random baseline's demo draw (evaluation seed 0)

SELECTIONS: tuple[str, ...] = ("random", "dynamic", "dual")


@dataclass(frozen=True)
class Ablation:
    """One row of the paper's component table: how demos are chosen and whether the prompt
    carries skill labels (the recomposer always recomposes labels: it takes the selection only)."""

    name: str
    paper_name: str
    selection: str
    skills: bool
    description: str


# The paper's component ablation table (sec. 4.3), in its order; the only copy.
ABLATIONS: dict[str, Ablation] = {
    a.name: a
    for a in (
        Ablation("bs", "BS", "random", False, "baseline: random seen-task demos, X-ICM prompt"),
        Ablation("ddl", "DDL", "dynamic", False, "+ dynamic demonstrations library"),
        Ablation("cdl", "CDL", "dual", False, "+ coverage-aware demonstrations library"),
        Ablation("sa-icl", "SA-ICL", "dual", True, "+ skill-augmented prompt (the full method)"),
    )
}


def select_demos(
    retriever: DualLibraryRetriever,
    plan: Sequence[Any],
    feature: np.ndarray | None,
    *,
    selection: str,
    k_sim: int,
    k_cov: int,
    seed: int = RANDOM_SEED,
    exclude: Collection[str | int] = (),
    pin: Collection[str | int] = (),
) -> RetrievalResult:
    if selection not in SELECTIONS:
        raise RetrievalError(f"unknown demo selection {selection!r}; valid: {', '.join(SELECTIONS)}")
    n = k_sim + k_cov
    if selection == "random":
        banned = set(retriever.positions(exclude))
        pool = [i for i in range(len(retriever)) if i not in banned]
        rng = np.random.default_rng(seed)
        drawn = [int(i) for i in rng.choice(pool, size=min(n, len(pool)), replace=False)] if pool else []
        # Pinned demos go first into D_dyn, so pinning the draw with k_sim = its size yields it.
        return retriever.retrieve(plan, feature, pin=drawn, k_sim=len(drawn), k_cov=0, exclude=exclude)
    if selection == "dynamic":
        return retriever.retrieve(plan, feature, k_sim=n, k_cov=0, exclude=exclude, pin=pin)
    return retriever.retrieve(plan, feature, k_sim=k_sim, k_cov=k_cov, exclude=exclude, pin=pin)
