"""Dual-library retrieval (paper, Algorithm 1, phases 2 and 3) over a whole library at once.

The dynamic library ranks every demo by the fused score and keeps the top k_sim; the
coverage-aware library then greedily adds up to k_cov demos that fill the plan's coverage gap.
Everything is vectorised over demos: a (N, D) feature matrix and the bit-packed token index.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dr_core.config import RetrievalConfig
from dr_core.exceptions import RetrievalError
from dr_core.retrieve.coverage import greedy_coverage, idf_weight
from dr_core.retrieve.dynamic import l2_normalize, minmax_normalize, top_k
from dr_core.retrieve.tokens import SkillSeq, TokenIndex, coverage_tokens, sorted_tokens


@dataclass(frozen=True, kw_only=True)
class RetrievedDemo:
    """One chosen demo and why it was chosen."""

    index: int  # position in the library
    demo_id: str
    library: str  # "dynamic" or "coverage"
    rank: int  # 1-based position in the final demo list
    visual: float | None  # raw cosine similarity (None without visual features)
    visual_norm: float  # min-max normalised over the candidate pool
    plan: float  # s_plan
    fused: float  # alpha * visual_norm + (1 - alpha) * plan
    pinned: bool = False
    coverage_score: float | None = None  # Score(d) when the coverage library picked it
    new_tokens: tuple[str, ...] = ()  # gap tokens this pick filled

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "demo_id": self.demo_id,
            "library": self.library,
            "rank": self.rank,
            "visual": self.visual,
            "visual_norm": self.visual_norm,
            "plan": self.plan,
            "fused": self.fused,
            "pinned": self.pinned,
            "coverage_score": self.coverage_score,
            "new_tokens": list(self.new_tokens),
        }


@dataclass(frozen=True, kw_only=True)
class Scores:
    """Per-demo scores over the whole library (NaN for demos outside the candidate pool)."""

    visual: np.ndarray | None
    visual_norm: np.ndarray
    plan: np.ndarray
    fused: np.ndarray


@dataclass(frozen=True, kw_only=True)
class RetrievalResult:
    plan: tuple[str, ...]
    plan_tokens: tuple[str, ...]
    dynamic: tuple[RetrievedDemo, ...]
    coverage: tuple[RetrievedDemo, ...]
    gap_before: tuple[str, ...]  # plan tokens the dynamic demos miss
    gap_after: tuple[str, ...]  # what is still missing after the coverage picks
    config: RetrievalConfig = field(default_factory=RetrievalConfig)
    scores: Scores | None = field(default=None, repr=False, compare=False)

    @property
    def demos(self) -> tuple[RetrievedDemo, ...]:
        """D = D_dyn then D_cov, the order the prompt shows them."""
        return self.dynamic + self.coverage

    @property
    def indices(self) -> list[int]:
        return [d.index for d in self.demos]

    def to_dict(self) -> dict[str, Any]:
        return {
            "plan": list(self.plan),
            "plan_tokens": list(self.plan_tokens),
            "gap_before": list(self.gap_before),
            "gap_after": list(self.gap_after),
            "config": {
                "alpha": self.config.alpha,
                "lam": self.config.lam,
                "beta": self.config.beta,
                "gamma": self.config.gamma,
                "k_sim": self.config.k_sim,
                "k_cov": self.config.k_cov,
                "gap_only": self.config.gap_only,
            },
            "demos": [d.to_dict() for d in self.demos],
        }


class DualLibraryRetriever:
    """Dynamic + coverage-aware retrieval over one library.

    Args:
        skills: one skill sequence per demo (SkillLabel objects or their text).
        features: (N, D) global image features of each demo's first observation, or None to
            retrieve by plan similarity alone (then every normalised visual score is 0).
        demo_ids: ids reported in results (default: the positions as strings).
        config: the paper's hyperparameters.
    """

    def __init__(
        self,
        skills: Sequence[SkillSeq],
        features: np.ndarray | None = None,
        demo_ids: Sequence[str] | None = None,
        config: RetrievalConfig | None = None,
    ):
        self.config = config or RetrievalConfig()
        self.index = TokenIndex(skills)
        n = len(self.index)
        self.demo_ids = tuple(demo_ids) if demo_ids is not None else tuple(str(i) for i in range(n))
        if len(self.demo_ids) != n:
            raise RetrievalError(f"{n} skill sequences but {len(self.demo_ids)} demo ids")
        self._id_pos = {d: i for i, d in enumerate(self.demo_ids)}
        if features is not None:
            features = np.asarray(features)
            if features.ndim != 2 or len(features) != n:
                raise RetrievalError(
                    f"features must be a (num_demos, dim) matrix with {n} rows, got shape {features.shape}"
                )
            features = l2_normalize(features)
        self.features = features
        # IDF over the coverage library (the whole seen library): w_t is fixed per library.
        df = self.index.document_frequency()
        self.weights = {t: idf_weight(d, n, self.config.beta) for t, d in df.items()}

    @classmethod
    def from_demos(
        cls, demos: Sequence[Any], features: np.ndarray | None = None, config: RetrievalConfig | None = None
    ) -> DualLibraryRetriever:
        """Build from :class:`~dr_core.data.records.Demo` records."""
        return cls([d.skills for d in demos], features, [d.id for d in demos], config)

    def __len__(self) -> int:
        return len(self.index)

    def tokens_in_no_demo(self, tokens: Iterable[str]) -> list[str]:
        """The ``tokens`` (in their order) that no library demo holds (they have no IDF weight):
        gap tokens that no pick of the coverage-aware library can fill, whatever k_cov is."""
        return [t for t in tokens if t not in self.weights]

    def positions(self, ids: Collection[str | int]) -> list[int]:
        """Library positions of demo ids (ints pass through); unknown ids raise, naming a few valid ones."""
        out = []
        for x in ids:
            if isinstance(x, int | np.integer) and not isinstance(x, bool):
                if not 0 <= int(x) < len(self):
                    raise RetrievalError(f"demo index {x} out of range 0..{len(self) - 1}")
                out.append(int(x))
            elif x in self._id_pos:
                out.append(self._id_pos[x])
            else:
                examples = ", ".join(self.demo_ids[:5])
                raise RetrievalError(f"unknown demo id {x!r}; ids look like: {examples}, ...")
        return out

    # -- phase 2: the dynamic library -------------------------------------------------------
    def score(
        self, plan: SkillSeq, query_feature: np.ndarray | None = None, pool: np.ndarray | None = None
    ) -> Scores:
        """Visual, normalised visual, plan and fused scores of every demo in ``pool``."""
        n = len(self)
        pool = np.arange(n) if pool is None else np.asarray(pool, dtype=np.int64)
        s_plan = self.index.plan_similarity(plan, self.config.lam)
        visual = None
        v_norm = np.full(n, np.nan)
        if query_feature is not None and self.features is None:
            raise RetrievalError("a query feature was given but the library has no visual features")
        if query_feature is not None and self.features is not None:
            q = np.asarray(query_feature, dtype=np.float32).reshape(-1)
            if q.shape[0] != self.features.shape[1]:
                raise RetrievalError(
                    f"query feature has {q.shape[0]} dimensions, library features have "
                    f"{self.features.shape[1]}; use the encoder that built the library"
                )
            visual = np.full(n, np.nan)
            # One matmul over all rows: indexing the (N, D) matrix by the pool first would copy it.
            visual[pool] = (self.features @ l2_normalize(q))[pool]
            v_norm[pool] = minmax_normalize(visual[pool])
        else:
            v_norm[pool] = 0.0
        fused = np.full(n, np.nan)
        a = self.config.alpha
        fused[pool] = a * v_norm[pool] + (1.0 - a) * s_plan[pool]
        return Scores(visual=visual, visual_norm=v_norm, plan=s_plan, fused=fused)

    # -- phases 2 + 3 ------------------------------------------------------------------------
    def retrieve(
        self,
        plan: SkillSeq,
        query_feature: np.ndarray | None = None,
        *,
        exclude: Collection[str | int] = (),
        pin: Collection[str | int] = (),
        k_sim: int | None = None,
        k_cov: int | None = None,
    ) -> RetrievalResult:
        """Choose D = D_dyn + D_cov for a predicted plan S_hat.

        ``exclude`` removes demos from both libraries; ``pin`` forces demos into D_dyn ahead of
        the ranking (they take k_sim slots).
        """
        cfg = self.config
        k_sim = cfg.k_sim if k_sim is None else k_sim
        k_cov = cfg.k_cov if k_cov is None else k_cov
        if k_sim < 0 or k_cov < 0:
            raise RetrievalError(f"k_sim and k_cov must be >= 0, got {k_sim}, {k_cov}")
        plan = [p for p in plan if p is not None]
        n = len(self)
        excluded = set(self.positions(exclude))
        pinned = [p for p in dict.fromkeys(self.positions(pin)) if p not in excluded]
        mask = np.ones(n, dtype=bool)
        mask[list(excluded)] = False
        pool = np.flatnonzero(mask)
        scores = self.score(plan, query_feature, pool)

        # D_dyn: pins first, then the best fused scores.
        mask[pinned] = False
        ranked = top_k(scores.fused, max(0, k_sim - len(pinned)), np.flatnonzero(mask))
        dyn_idx = pinned + [int(i) for i in ranked]
        mask[dyn_idx] = False

        plan_tokens = coverage_tokens(plan)
        covered: set[str] = set()
        for i in dyn_idx:
            covered |= self.index.tokens_of(i)
        gap = plan_tokens - covered
        gap_before = sorted_tokens(gap)

        # D_cov: the coverage-aware library's greedy over what D_dyn and the exclusions left.
        cov_picks, gap = greedy_coverage(
            self.index, self.weights, gap, covered, mask, k_cov=k_cov, gamma=cfg.gamma, gap_only=cfg.gap_only
        )

        def _entry(i: int, library: str, rank: int, **extra: Any) -> RetrievedDemo:
            return RetrievedDemo(
                index=i,
                demo_id=self.demo_ids[i],
                library=library,
                rank=rank,
                visual=None if scores.visual is None else float(scores.visual[i]),
                visual_norm=float(scores.visual_norm[i]),
                plan=float(scores.plan[i]),
                fused=float(scores.fused[i]),
                **extra,
            )

        dynamic = tuple(_entry(i, "dynamic", r + 1, pinned=i in pinned) for r, i in enumerate(dyn_idx))
        coverage = tuple(
            _entry(p.index, "coverage", len(dynamic) + r + 1, coverage_score=p.score, new_tokens=p.new_tokens)
            for r, p in enumerate(cov_picks)
        )
        return RetrievalResult(
            plan=tuple(str(p) for p in plan),
            plan_tokens=sorted_tokens(plan_tokens),
            dynamic=dynamic,
            coverage=coverage,
            gap_before=gap_before,
            gap_after=sorted_tokens(gap),
            config=replace(cfg, k_sim=k_sim, k_cov=k_cov),
            scores=scores,
        )
