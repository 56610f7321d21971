"""Retrieve: the planner's skill sequence and the dual-library demonstration retrieval.

- the dynamic library (``dynamic``: fused visual and plan similarity) and the coverage-aware
  library (``coverage``: greedy IDF-weighted cover of the plan's missing tokens), joined in
  ``retriever``; ``selection`` switches between them for the ablations;
- ``planner``: the LLM planner that predicts an unseen task's skill sequence.
"""

from dr_core.retrieve.coverage import idf_weight, idf_weights, select_coverage
from dr_core.retrieve.dynamic import (
    fuse_scores,
    jaccard,
    l2_normalize,
    minmax_normalize,
    plan_similarity,
    top_k,
    visual_similarity,
)
from dr_core.retrieve.retriever import DualLibraryRetriever, RetrievalResult, RetrievedDemo, Scores
from dr_core.retrieve.tokens import TokenIndex, coverage_tokens, verb_bigrams, verb_set, verbs_of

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
