"""Retrieval quality without an LLM: skill-token recall and plan match against random selection."""

from __future__ import annotations

from dataclasses import replace

from dr_core.envs import task_names  # noqa: E402
from dr_core.evaluation.quality import quality_markdown, retrieval_quality

L2_TASK = task_names("unseen_l2")[0]  # a Level-2 task of the registry


def test_recall_grows_from_zero_demos_and_beats_random_at_few(recompose_config):
    cfg = replace(
        recompose_config,
        tasks=(L2_TASK,),
        grid="demos",
        grid_values=("0", "5"),
        episodes=1,
        seeds=3,
    )
    q = retrieval_quality(cfg)
    s = q["summary"]
    assert s["demos=0"]["recall_all"] == 0.0 and s["demos=0"]["recall_random_all"] == 0.0
    assert 0.0 < s["demos=5"]["recall_all"] <= q["plan_match"]["recall_ceiling_all"] <= 1.0
    assert s["demos=5"]["recall_all"] >= s["demos=5"]["recall_random_all"]
    assert q["plan_match"]["plan_match_all"] == 1.0  # the expert planner's S_hat is the expert plan
    cov = q["tasks"][L2_TASK]["coverage"]["demos=5"]  # the dual library's coverage side, per task
    assert set(cov) == {"picks", "gap", "fillable", "filled", "dynamic_tasks"}
    assert cov["filled"] <= cov["fillable"] <= cov["gap"]
    assert 0.0 <= q["tasks"][L2_TASK]["plan_one_task"] <= 1.0
    assert 0 <= cov["picks"] <= 3 and cov["dynamic_tasks"] >= 1
    md = quality_markdown(q)
    assert "Coverage-aware library (demos=5)" in md and f"| {L2_TASK} | 2 |" in md
    assert "with a gap some library demo can fill:" in md and "| fillable |" in md
    assert "| demos=5 | dual | 2 | 3 |" in md and "expert planner: S_hat is the expert plan" in md


def test_a_task_that_fails_is_reported_and_the_others_still_measured(recompose_config):
    from dr_core.workspace import Workspace

    cfg = replace(
        recompose_config, tasks=("close_drawer", L2_TASK), grid="demos", grid_values=("5",), seeds=1
    )
    ws = Workspace(cfg.run.library, cfg.run.override(encoder="none", planner="expert"))
    real = ws.expert_plan

    def broken(task, *a, **kw):
        if task == "close_drawer":
            raise RuntimeError("the expert of close_drawer fell over")
        return real(task, *a, **kw)

    ws.expert_plan = broken
    try:
        q = retrieval_quality(cfg, workspace=ws)
    finally:
        ws.close()
    assert set(q["tasks"]) == {L2_TASK}
    assert q["skipped"] == {"close_drawer": "RuntimeError: the expert of close_drawer fell over"}
    assert (
        "**close_drawer not measured**: RuntimeError: the expert of close_drawer fell over"
        in quality_markdown(q)
    )


def test_one_task_cover_and_fillable_gap_explain_an_idle_coverage_library():
    """The two reasons the coverage-aware library adds nothing: one seen task already holds the
    whole plan, or the gap's tokens are in no library demo."""
    from types import SimpleNamespace

    from dr_core.evaluation.quality import _coverage_stats, _one_task_cover

    tasks = {"close_box": {"V:Reach", "V:Close", "B:Reach->Close"}, "push_buttons": {"V:Press"}}
    assert _one_task_cover({"V:Reach", "V:Close"}, tasks)
    assert not _one_task_cover({"V:Close", "V:Press"}, tasks)  # two tasks needed: a fillable gap
    demos = [SimpleNamespace(task="close_box")]
    result = SimpleNamespace(
        gap_before=("V:Press", "B:Close->Close"),
        gap_after=("B:Close->Close",),
        coverage=(object(),),
        dynamic=(SimpleNamespace(index=0),),
    )
    stats = _coverage_stats(result, demos, library_tokens={"V:Press", "V:Close"})
    assert stats == {"picks": 1.0, "gap": 2.0, "fillable": 1.0, "filled": 1.0, "dynamic_tasks": 1.0}
