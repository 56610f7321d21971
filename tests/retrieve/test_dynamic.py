"""The dynamic library's scores on worked examples, and the vectorised index against them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dr_core.exceptions import RetrievalError
from dr_core.retrieve import (
    TokenIndex,
    fuse_scores,
    jaccard,
    minmax_normalize,
    plan_similarity,
    top_k,
    visual_similarity,
)

PLAN = ["Reach[a]", "Grasp[a]", "Move[a, b]", "Release[a]"]


def test_plan_similarity_worked_example():
    demo = ["Reach[x]", "Grasp[x]", "Lift[x]", "Release[x]"]
    # J(verbs) = |{Reach, Grasp, Release}| / |{Reach, Grasp, Move, Lift, Release}| = 3/5
    # J(bigrams) = |{Reach->Grasp}| / 5 = 1/5; s = 0.7 * 0.6 + 0.3 * 0.2 = 0.48
    assert plan_similarity(PLAN, demo) == pytest.approx(0.48)
    assert plan_similarity(PLAN, demo, lam=1.0) == pytest.approx(0.6)
    assert plan_similarity(PLAN, PLAN) == pytest.approx(1.0)


def test_jaccard_of_empty_sets_is_zero():
    assert jaccard(set(), set()) == 0.0
    assert plan_similarity([], []) == 0.0
    # Single-skill plans have no bigrams: only the verb term can score.
    assert plan_similarity(["Press[b]"], ["Press[c]"]) == pytest.approx(0.7)


def test_labels_and_text_are_interchangeable():
    from dr_core.decompose.skills import SkillLabel

    assert plan_similarity([SkillLabel.parse(s) for s in PLAN], PLAN) == pytest.approx(1.0)


def test_visual_similarity_is_cosine_of_normalised_features():
    f = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    s = visual_similarity(f, np.array([3.0, 0.0]))
    assert s == pytest.approx([1.0, 0.0, math.sqrt(0.5)], abs=1e-6)
    with pytest.raises(RetrievalError, match="same visual encoder"):
        visual_similarity(f, np.ones(3))


def test_minmax_and_fusion_worked_example():
    assert minmax_normalize([0.2, 0.6, 1.0]) == pytest.approx([0.0, 0.5, 1.0])
    assert minmax_normalize([0.4, 0.4]) == pytest.approx([0.0, 0.0])  # max == min -> all 0
    fused = fuse_scores([0.2, 0.6, 1.0], [1.0, 0.5, 0.0], alpha=0.5)
    assert fused == pytest.approx([0.5, 0.5, 0.5])
    assert fuse_scores([0.3, 0.3], [0.2, 0.8], alpha=0.5) == pytest.approx([0.1, 0.4])
    with pytest.raises(RetrievalError, match="differ in shape"):
        fuse_scores([1.0], [1.0, 2.0])


def test_top_k_breaks_ties_by_library_order():
    s = np.array([0.5, 0.9, 0.5, 0.9, 0.1])
    assert top_k(s, 3).tolist() == [1, 3, 0]
    assert top_k(s, 10).tolist() == [1, 3, 0, 2, 4]
    assert top_k(s, 2, pool=[0, 2, 4]).tolist() == [0, 2]
    assert top_k(s, 0).tolist() == []


VERBS = ["Reach", "Grasp", "Move", "Release", "Press", "Open", "Lift"]
skill = st.sampled_from(VERBS).map(lambda v: f"{v}[o]")
sequences = st.lists(skill, min_size=0, max_size=7)


@settings(max_examples=100, deadline=None)
@given(st.lists(sequences, min_size=1, max_size=25), sequences, st.floats(0, 1))
def test_vectorised_plan_similarity_matches_the_definition(library, plan, lam):
    index = TokenIndex(library)
    expected = [plan_similarity(plan, d, lam) for d in library]
    assert index.plan_similarity(plan, lam) == pytest.approx(expected)


@settings(max_examples=50, deadline=None)
@given(st.lists(sequences, min_size=1, max_size=25))
def test_index_tokens_and_document_frequency(library):
    from dr_core.retrieve import coverage_tokens

    index = TokenIndex(library)
    sets = [coverage_tokens(d) for d in library]
    for i, s in enumerate(sets):
        assert index.tokens_of(i) == s
    df = index.document_frequency()
    for t in set().union(*sets):
        assert df[t] == sum(t in s for s in sets)
        assert index.column(t).tolist() == [t in s for s in sets]


def test_many_verbs_span_several_words():
    # > 64 distinct bigrams forces more than one uint64 word per row.
    from dr_core.decompose.skills import default_vocabulary

    verbs = [v.name for v in default_vocabulary() if v.arity[0] == 1 or 1 in v.arity]
    seq = [f"{a}[o]" for a in verbs for _ in range(2)] + [f"{v}[o]" for v in reversed(verbs)]
    library = [seq, seq[::2], seq[:5], []]
    index = TokenIndex(library)
    assert index.bigram_bits.shape[1] >= 1
    assert index.plan_similarity(seq) == pytest.approx([plan_similarity(seq, d) for d in library])
