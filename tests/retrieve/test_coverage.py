"""The coverage-aware library's IDF weights and greedy, on worked examples."""

from __future__ import annotations

import math

import pytest

from dr_core.exceptions import RetrievalError
from dr_core.retrieve import coverage_tokens, idf_weights, select_coverage


def test_coverage_tokens_are_object_agnostic():
    assert coverage_tokens(["Reach[a]", "Grasp[a]", "Place[a, b]"]) == {
        "V:Reach",
        "V:Grasp",
        "V:Place",
        "B:Reach->Grasp",
        "B:Grasp->Place",
    }
    assert coverage_tokens(["Grasp[cup]"]) == coverage_tokens(["Grasp[red_block]"]) == {"V:Grasp"}
    assert coverage_tokens([]) == set()


def test_idf_worked_example():
    w = idf_weights([{"V:Press"}, {"V:Reach"}, {"V:Reach"}], beta=0.5)
    # N = 3: df(Press) = 1 -> (ln(4/2) + 1) ** 0.5; df(Reach) = 2 -> (ln(4/3) + 1) ** 0.5
    assert w["V:Press"] == pytest.approx(math.sqrt(math.log(2) + 1))
    assert w["V:Reach"] == pytest.approx(math.sqrt(math.log(4 / 3) + 1))
    assert idf_weights([{"a"}, {"a"}], beta=1.0)["a"] == pytest.approx(1.0)
    assert idf_weights([{"a"}], beta=0.0)["a"] == pytest.approx(1.0)


ONES = {
    t: 1.0
    for t in [
        "V:Press",
        "V:Open",
        "V:Reach",
        "V:Grasp",
        "V:Lift",
        "B:Open->Press",
        "B:Reach->Open",
        "B:Grasp->Lift",
        "B:Lift->Press",
    ]
}


def test_greedy_prefers_more_gap_per_length_and_breaks_ties_by_order():
    gap = {"V:Press", "V:Open", "B:Open->Press"}
    candidates = [
        ["Press[b]"],  # 1 / 1.03
        ["Open[d]", "Press[b]"],  # 3 / 1.06: best
        ["Open[d]", "Press[b]"],  # same score, later: loses the tie
    ]
    assert select_coverage(gap, set(), candidates, ONES) == [1]  # gap empty after one pick


def test_greedy_updates_the_gap_after_each_pick():
    w = dict(ONES, **{"V:Open": 2.0})
    candidates = [["Press[b]"], ["Open[d]"], ["Open[d]", "Reach[x]"]]
    assert select_coverage({"V:Press", "V:Open"}, set(), candidates, w) == [1, 0]
    assert select_coverage({"V:Press", "V:Open"}, set(), candidates, w, k_cov=1) == [1]
    assert select_coverage({"V:Press", "V:Open"}, set(), candidates, w, exclude=[1]) == [2, 0]


def test_length_penalty():
    # One useful token each; the longer demo is penalised by 1 / (1 + gamma * |S_d|).
    candidates = [["Reach[x]", "Reach[y]", "Reach[z]", "Press[b]"], ["Press[b]"]]
    assert select_coverage({"V:Press"}, set(), candidates, ONES) == [1]
    assert select_coverage({"V:Press"}, set(), candidates, ONES, gamma=0.0) == [0]


def test_gap_only_versus_the_paper_formula():
    # gap_only counts only what the plan is missing; the printed formula counts every
    # uncovered token, so it prefers the long demo full of unrelated skills.
    candidates = [["Press[b]"], ["Grasp[x]", "Lift[x]", "Press[b]"]]
    assert select_coverage({"V:Press"}, {"V:Reach"}, candidates, ONES) == [0]
    assert select_coverage({"V:Press"}, {"V:Reach"}, candidates, ONES, gap_only=False) == [1]


def test_stops_when_nothing_adds_anything():
    assert select_coverage({"V:Pour"}, set(), [["Press[b]"], []], ONES) == []
    assert select_coverage(set(), set(), [["Press[b]"]], ONES) == []
    assert select_coverage({"V:Press"}, set(), [["Press[b]"]], ONES, k_cov=0) == []


def test_missing_weight_is_an_error():
    with pytest.raises(RetrievalError, match="no IDF weight for token 'V:Pour'"):
        select_coverage({"V:Pour"}, set(), [["Pour[cup, bowl]"]], ONES)
