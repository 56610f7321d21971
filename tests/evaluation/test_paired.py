"""cdl - ddl over paired episodes: the arithmetic, the bootstrap interval, and the report's
Level-3 column and coverage-gain table."""

from __future__ import annotations

import pytest

from dr_core.envs import task_names
from dr_core.evaluation import summarize, to_markdown
from dr_core.evaluation.paired import paired_difference
from dr_core.evaluation.report import coverage_gain

from .test_report import rows

L1, L3 = task_names("unseen_l1")[0], task_names("unseen_l3")[:2]


def test_the_difference_is_the_mean_of_task_means_over_pairs_only():
    data = (
        rows("cdl", L3[0], 0, [1, 1, 1, 0])  # 3 of 4
        + rows("ddl", L3[0], 0, [1, 0, 0, 0])  # 1 of 4: +50 points
        + rows("cdl", L3[1], 0, [0, 0])  # only episodes 0 and 1 are paired
        + rows("ddl", L3[1], 0, [0, 1, 1, 1])  # -50 on its pairs
    )
    d = paired_difference(data, "cdl", "ddl", L3)
    assert d.mean == pytest.approx(0.0) and (d.pairs, d.tasks, d.differing) == (6, 2, 3)
    assert d.low < 0.0 < d.high and -100.0 <= d.low and d.high <= 100.0
    only = paired_difference(data, "cdl", "ddl", [L3[0]])
    assert only.mean == pytest.approx(50.0) and only.low <= 50.0 <= only.high
    # the interval is reproducible: a fixed bootstrap seed
    assert paired_difference(data, "cdl", "ddl", L3) == d


def test_identical_methods_differ_by_exactly_zero():
    data = rows("cdl", L3[0], 0, [1, 0, 1]) + rows("ddl", L3[0], 0, [1, 0, 1])
    d = paired_difference(data, "cdl", "ddl", L3)
    assert (d.mean, d.low, d.high, d.differing) == (0.0, 0.0, 0.0, 0)
    assert paired_difference(data, "cdl", "ddl", [L1]).mean is None  # no pairs: no number


def test_the_gain_uses_the_runs_own_planner_not_the_oracle_row():
    methods = [
        {"name": "recompose/ddl", "value": "ddl", "planner": "llm"},
        {"name": "recompose/cdl", "value": "cdl", "planner": "llm"},
        {"name": "recompose/cdl (oracle plan)", "value": "cdl", "planner": "expert"},
    ]
    data = rows("recompose/cdl", L3[0], 0, [1, 1]) + rows("recompose/ddl", L3[0], 0, [0, 1])
    data += rows("recompose/cdl (oracle plan)", L3[0], 0, [0, 0])
    gain = coverage_gain(data, methods, "llm", {L3[0]: 3, L1: 1})
    assert (gain["a"], gain["b"]) == ("recompose/cdl", "recompose/ddl")
    assert gain["level3"]["mean"] == 50.0 and gain["overall"]["mean"] == 50.0
    assert gain["level1"]["mean"] is None and "level2" not in gain  # no Level-2 task in the run
    assert coverage_gain(data, methods[:1], "llm", {L3[0]: 3}) is None  # no cdl row


def test_a_level3_run_has_its_column_and_the_gain_table():
    tasks = (L1, L3[0])
    data = rows("ddl", L1, 0, [1, 0]) + rows("ddl", L3[0], 0, [0, 0])
    data += rows("cdl", L1, 0, [1, 0]) + rows("cdl", L3[0], 0, [1, 0])
    methods = [
        {"name": "ddl", "value": "ddl", "planner": "llm"},
        {"name": "cdl", "value": "cdl", "planner": "llm"},
    ]
    report = {
        "tasks": [{"name": L1, "level": 1}, {"name": L3[0], "level": 3}],
        "methods": methods,
        "results": summarize(data, tasks, ["ddl", "cdl"], seeds=1),
        "coverage_gain": coverage_gain(data, methods, "llm", {L1: 1, L3[0]: 3}),
        "config": {"grid": "components", "seeds": 1, "episodes": 2, "max_steps": None,
                   "run": {"predictor": {"kind": "icl"}, "planner": "llm", "env": "mujoco"}},
        "config_hash": "abc", "code_version": "0.1.0", "episodes_expected_per_method": 4,
        "episodes_stored": {"ddl": 4, "cdl": 4}, "harness_errors": 0, "benchmark_note": None,
        "reference": [],
    }  # fmt: skip
    md = to_markdown(report)
    from dr_core.evaluation.reference import abbreviation

    assert f"| Method | Plan | {abbreviation(L1)} | L-1 | L-2 | {abbreviation(L3[0])} | L-3 | All |" in md
    assert "| cdl | LLM planner | 50.0 | 50.0 ± 0.0 | - | 50.0 | 50.0 ± 0.0 | 50.0 ± 0.0 |" in md
    assert "| | L-1 | L-2 | L-3 | All |" in md
    assert "| cdl - ddl | +0.0 [+0.0, +0.0] (0/2 differ) | - | +50.0 [+0.0, +100.0] (1/2 differ) |" in md
