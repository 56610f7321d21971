"""DualLibraryRetriever: the vectorised pipeline against the reference definitions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dr_core.config import RetrievalConfig
from dr_core.exceptions import RetrievalError
from dr_core.retrieve import (
    DualLibraryRetriever,
    coverage_tokens,
    fuse_scores,
    idf_weights,
    plan_similarity,
    select_coverage,
    visual_similarity,
)

LIBRARY = [
    [
        "Reach[red_block]",
        "Grasp[red_block]",
        "Lift[red_block]",
        "Place[red_block, bin]",
        "Release[red_block]",
    ],
    ["Reach[drawer_handle]", "Grasp[drawer_handle]", "Pull[drawer_handle]", "Release[drawer_handle]"],
    ["Reach[button]", "Press[button]"],
    ["Reach[cup]", "Grasp[cup]", "Lift[cup]", "Stack[cup, cup2]", "Release[cup]"],
]
PLAN = [
    "Reach[drawer_handle]",
    "Grasp[drawer_handle]",
    "Pull[drawer_handle]",
    "Release[drawer_handle]",
    "Reach[button]",
    "Press[button]",
]


def test_worked_example_with_coverage_fill():
    r = DualLibraryRetriever(LIBRARY, demo_ids=["a", "b", "c", "d"], config=RetrievalConfig(k_sim=1, k_cov=3))
    res = r.retrieve(PLAN)
    assert [d.demo_id for d in res.dynamic] == ["b"]  # the drawer demo matches the plan best
    assert res.gap_before == ("V:Press", "B:Reach->Press", "B:Release->Reach")
    (cov,) = res.coverage  # the button demo fills Press and Reach->Press; nothing has Release->Reach
    assert cov.demo_id == "c" and cov.library == "coverage" and cov.rank == 2
    assert cov.new_tokens == ("V:Press", "B:Reach->Press")
    assert res.gap_after == ("B:Release->Reach",)
    # Score = (w(V:Press) + w(B:Reach->Press)) / (1 + 0.03 * 2), both tokens in 1 of 4 demos.
    w = (np.log(5 / 2) + 1) ** 0.5
    assert cov.coverage_score == pytest.approx(2 * w / 1.06)
    # Without visual features every normalised visual score is 0.
    assert all(d.visual is None and d.visual_norm == 0.0 for d in res.demos)
    assert res.dynamic[0].fused == pytest.approx(0.5 * plan_similarity(PLAN, LIBRARY[1]))


def test_visual_features_enter_the_fused_score():
    f = np.array([[1, 0], [0, 1], [1, 1], [1, -1]], dtype=float)
    r = DualLibraryRetriever(LIBRARY, f, config=RetrievalConfig(k_sim=4, k_cov=0))
    q = np.array([1.0, 0.1])
    res = r.retrieve(PLAN, q)
    vis = visual_similarity(f, q)
    plan = [plan_similarity(PLAN, d) for d in LIBRARY]
    fused = fuse_scores(vis, plan, 0.5)
    assert [d.index for d in res.dynamic] == sorted(range(4), key=lambda i: (-fused[i], i))
    for d in res.dynamic:
        assert d.visual == pytest.approx(vis[d.index], abs=1e-6)
        assert d.fused == pytest.approx(fused[d.index], abs=1e-6)


def test_exclude_and_pin():
    r = DualLibraryRetriever(LIBRARY, demo_ids=["a", "b", "c", "d"], config=RetrievalConfig(k_sim=2, k_cov=1))
    res = r.retrieve(PLAN, exclude=["b"], pin=["d"])
    ids = [d.demo_id for d in res.demos]
    assert "b" not in ids
    assert res.dynamic[0].demo_id == "d" and res.dynamic[0].pinned
    with pytest.raises(RetrievalError, match="unknown demo id 'zz'; ids look like: a, b, c, d"):
        r.retrieve(PLAN, exclude=["zz"])


def test_min_max_runs_over_the_candidate_pool_only():
    f = np.array([[1, 0], [0, 1], [1, 1], [1, -1]], dtype=float)
    r = DualLibraryRetriever(LIBRARY, f, config=RetrievalConfig(k_sim=3, k_cov=0))
    res = r.retrieve(PLAN, np.array([1.0, 0.0]), exclude=[0])  # 0 is the visually best one
    norms = {d.index: d.visual_norm for d in res.dynamic}
    assert max(norms.values()) == pytest.approx(1.0) and min(norms.values()) == pytest.approx(0.0)


def test_bad_inputs():
    with pytest.raises(RetrievalError, match="4 rows"):
        DualLibraryRetriever(LIBRARY, np.ones((3, 2)))
    r = DualLibraryRetriever(LIBRARY, np.ones((4, 2)))
    with pytest.raises(RetrievalError, match="query feature has 3 dimensions"):
        r.retrieve(PLAN, np.ones(3))
    with pytest.raises(RetrievalError, match="no visual features"):
        DualLibraryRetriever(LIBRARY).retrieve(PLAN, np.ones(2))


def test_json_ready_result():
    import json

    res = DualLibraryRetriever(LIBRARY).retrieve(PLAN)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["plan"] == PLAN and d["demos"][0]["library"] == "dynamic"
    assert d["config"]["k_sim"] == 17


VERBS = ["Reach", "Grasp", "Move", "Release", "Press", "Open", "Lift", "Push"]
sequences = st.lists(st.sampled_from(VERBS).map(lambda v: f"{v}[o]"), min_size=0, max_size=6)


@settings(max_examples=80, deadline=None)
@given(
    st.lists(sequences, min_size=1, max_size=30),
    sequences,
    st.integers(0, 6),
    st.integers(0, 4),
    st.booleans(),
    st.integers(0, 2**31 - 1),
)
def test_vectorised_retrieval_matches_the_reference(library, plan, k_sim, k_cov, gap_only, seed):
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(len(library), 4))
    query = rng.normal(size=4)
    cfg = RetrievalConfig(k_sim=k_sim, k_cov=k_cov, gap_only=gap_only)
    res = DualLibraryRetriever(library, features, config=cfg).retrieve(plan, query)

    # Dynamic library by the definitions, one demo at a time.
    fused = fuse_scores(visual_similarity(features, query), [plan_similarity(plan, d) for d in library])
    expected_dyn = sorted(range(len(library)), key=lambda i: (-round(fused[i], 9), i))[:k_sim]
    got_dyn = [d.index for d in res.dynamic]
    assert np.allclose([fused[i] for i in got_dyn], [fused[i] for i in expected_dyn])

    # Coverage library by the reference greedy, from the same dynamic set.
    covered = set().union(*[coverage_tokens(library[i]) for i in got_dyn]) if got_dyn else set()
    gap = coverage_tokens(plan) - covered
    assert set(res.gap_before) == gap
    weights = idf_weights([coverage_tokens(d) for d in library])
    expected_cov = select_coverage(
        gap, covered, library, weights, k_cov=k_cov, gap_only=gap_only, exclude=got_dyn
    )
    assert [d.index for d in res.coverage] == expected_cov
