"""The coverage-aware library's target on the shipped library, as the paper's algorithm implies
it: with the expert plans, it picks a demo on every unseen task whose gap some library demo can
fill (Levels 1, 2 and 3), and so on at least half of the compositional (Level-3) tasks."""

from __future__ import annotations

from dr_core.envs import task_names
from dr_core.evaluation.protocol import EvalConfig
from dr_core.evaluation.quality import retrieval_quality
from dr_core.run_config import RunConfig


def test_it_picks_wherever_the_gap_is_fillable_and_on_most_level3_tasks(shipped_copy):
    tasks = (*task_names("unseen"), *task_names("unseen_l3"))
    cfg = EvalConfig(
        run=RunConfig(library=str(shipped_copy), planner="expert", predictor={"kind": "recompose"}),
        tasks=tasks,
        seeds=1,
        episodes=1,
        grid="components",
        grid_values=("cdl",),
    )
    q = retrieval_quality(cfg)
    assert not q["skipped"], q["skipped"]
    cov = {t: q["tasks"][t]["coverage"]["recompose/cdl"] for t in tasks}
    fillable = {t for t, c in cov.items() if c["fillable"] > 0}
    picked = {t for t, c in cov.items() if c["picks"] > 0}
    assert fillable <= picked, f"a fillable gap left unfilled on {sorted(fillable - picked)}"
    assert all(cov[t]["filled"] == cov[t]["fillable"] for t in fillable)  # the picks fill all of it
    level3 = set(task_names("unseen_l3"))
    assert 2 * len(picked & level3) >= len(level3), f"picks on {sorted(picked & level3)} only"
