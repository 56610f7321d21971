"""Dual-library demonstration retrieval: the dynamic library and the coverage-aware library."""

from dr_core.retrieval.coverage import idf_weight, idf_weights, select_coverage
from dr_core.retrieval.dynamic import (
    fuse_scores,
    jaccard,
    l2_normalize,
    minmax_normalize,
    plan_similarity,
    top_k,
    visual_similarity,
)
from dr_core.retrieval.retriever import DualLibraryRetriever, RetrievalResult, RetrievedDemo, Scores
from dr_core.retrieval.tokens import TokenIndex, coverage_tokens, verb_bigrams, verb_set, verbs_of

__all__ = [
    "DualLibraryRetriever",
    "RetrievalResult",
    "RetrievedDemo",
    "Scores",
    "TokenIndex",
    "coverage_tokens",
    "fuse_scores",
    "idf_weight",
    "idf_weights",
    "jaccard",
    "l2_normalize",
    "minmax_normalize",
    "plan_similarity",
    "select_coverage",
    "top_k",
    "verb_bigrams",
    "verb_set",
    "verbs_of",
    "visual_similarity",
]
