"""dr eval with the LLM planner: the oracle-plan row apart, plan quality per task, the demos
really in the prompt, seeds that vary the scene (and copies flagged when they do not)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from dr_core.evaluation import EvalConfig, run_evaluation
from dr_core.evaluation.grids import make_grid
from dr_core.evaluation.protocol import jitter_scene
from dr_core.evaluation.quality import plan_metrics, skill_token_f1, verb_edit_distance
from dr_core.evaluation.report import to_markdown, write_report
from dr_core.llm import BaseClient, Completion
from dr_core.llm.constraints import SkillPlanConstraint
from dr_core.run_config import RunConfig, RunConfigError


class PlanningLLM(BaseClient):
    """Plans ``Reach[o], Reach[o], Close[o]`` over the scene's first object; no action replies."""

    name, model = "scripted", "planner"

    def _generate(self, messages, settings, constraint):
        assert isinstance(constraint, SkillPlanConstraint), "the recomposer asks only for plans"
        first = messages[-1].content.split("\n- ", 1)[1].split(":", 1)[0]
        return Completion(
            text=f"Reach[{first}], Reach[{first}], Close[{first}]", model=self.model, backend=self.name
        )


def test_plan_metrics():
    assert plan_metrics(["Reach[a]", "Grasp[a]"], ["Reach[a]", "Grasp[a]"]) == {
        "exact": 1.0,
        "verb_edit": 0.0,
        "f1": 1.0,
    }
    assert verb_edit_distance(["Reach[a]", "Lift[a]"], ["Reach[b]", "Grasp[b]", "Lift[b]"]) == 1
    # multisets of whole labels: one of the two Reach[a] matches, objects count
    assert skill_token_f1(["Reach[a]"], ["Reach[a]", "Reach[a]"]) == pytest.approx(2 / 3)
    assert skill_token_f1(["Reach[b]"], ["Reach[a]"]) == 0.0


def test_the_llm_planner_grid_has_a_separate_oracle_plan_row(recompose_config):
    llm_cfg = replace(recompose_config, run=recompose_config.run.override(planner="llm"))
    methods = make_grid(llm_cfg)
    assert [m.name for m in methods][-1] == "recompose/cdl (oracle plan)" and methods[-1].oracle
    assert not any(m.oracle for m in methods[:-1])
    assert all(m.oracle for m in make_grid(recompose_config))  # expert runs: all rows are oracle
    assert len(make_grid(replace(llm_cfg, oracle_row=False))) == 3


def test_jitter_moves_every_object_by_a_few_mm_and_replays_exactly():
    from dr_core.envs import make_env

    env = make_env("put_block_on_plate", render=False)
    try:
        env.reset(seed=10_000)
        state = env.get_state()
        before = {n: np.array(s.position) for n, s in env.reset(state=state)[1].objects.items()}
        moved = jitter_scene(env, state, np.random.default_rng(1), 3.0)
        after = {n: np.array(s.position) for n, s in env.reset(state=moved)[1].objects.items()}
        other = jitter_scene(env, state, np.random.default_rng(2), 3.0)
    finally:
        env.close()
    d = np.array([np.abs(after[n] - before[n])[:2].max() for n in before])
    assert np.all(d <= 0.0031) and np.any(d > 0.0002)
    assert json.dumps(other["physics"]) != json.dumps(moved["physics"])


def test_report_shows_oracle_row_plan_quality_demos_and_seed_variation(recompose_config, tmp_path):
    cfg = replace(
        recompose_config,
        run=recompose_config.run.override(planner="llm"),
        tasks=("close_drawer",),
        seeds=2,
        max_steps=3,
    )
    out = run_evaluation(cfg, tmp_path / "run", llm=PlanningLLM(), progress=False)
    assert out.harness_errors == 0
    report = write_report(tmp_path / "run", figures=False)
    md = to_markdown(report)
    assert report["planners"]["recompose/cdl (oracle plan)"] == "oracle plan"
    assert report["planners"]["recompose/cdl"] == "LLM planner"
    assert "| recompose/cdl (oracle plan) | **oracle plan** |" in md
    q = report["extras"]["recompose/cdl"]["plan_quality"]
    # the scripted plan against close_drawer's expert plan (Reach, Reach, Close[drawer])
    assert q["tasks"]["close_drawer"]["episodes"] == 2 and 0.0 <= q["f1"] <= 1.0
    assert report["extras"]["recompose/cdl (oracle plan)"]["plan_quality"]["f1"] == 1.0
    demos = report["extras"]["recompose/ddl"]["demos_in_prompt"]
    assert demos["queries"] >= 2 and demos["mean"] > 0
    assert "Plan quality of the LLM planner" in md and "Demos actually in the prompt" in md
    assert "jittered by up to ±3 mm" in md
    assert report["rotation_rounding"] == "floor"
    trace = json.loads((tmp_path / "run" / "report.json").read_text())
    assert trace["extras"]["recompose/cdl"]["rotation_rounding"] == ["floor"]


def test_seeds_that_are_copies_are_flagged(recompose_config, tmp_path):
    cfg = replace(recompose_config, tasks=("close_drawer",), seeds=2, max_steps=2, pose_jitter_mm=0.0)
    run_evaluation(cfg, tmp_path / "run", progress=False)
    report = write_report(tmp_path / "run", figures=False)
    assert report["extras"]["recompose/ddl"]["seeds"]["copies"]
    assert "seeds are copies" in to_markdown(report)
    assert "seeds replay" not in report["seed_variation"] and "jittered" not in report["seed_variation"]


def test_eval_config_validates_the_new_settings(shipped_copy):
    from dr_core.evaluation.exceptions import EvalError

    with pytest.raises(RunConfigError, match="mujoco, rlbench"):
        EvalConfig(run=RunConfig(library=str(shipped_copy), env="isaac"), tasks=("close_drawer",))
    with pytest.raises(RunConfigError, match="skill_augmented, xicm"):
        EvalConfig(
            run=RunConfig(library=str(shipped_copy), predictor={"prompt_style": "json"}),
            tasks=("close_drawer",),
        )
    with pytest.raises(EvalError, match="0..20"):
        EvalConfig(run=RunConfig(library=str(shipped_copy)), tasks=("close_drawer",), pose_jitter_mm=-1)


def test_bs_makes_no_plan_and_gets_no_plan_quality_row(recompose_config, hashed_llm, tmp_path):
    """bs draws its demos at random and never asks the planner: its plan column says "no plan"
    and it has no plan-quality row (an F1 of 0 there would read as a planner failure)."""
    cfg = replace(
        recompose_config,
        run=recompose_config.run.override(
            planner="llm", predictor={"kind": "icl"}, llm={"backend": "embedded", "model": "untuned"}
        ),
        grid_values=("bs",), tasks=("close_drawer",), seeds=1, max_steps=2, oracle_row=False,
    )  # fmt: skip
    run_evaluation(cfg, tmp_path / "run", llm=hashed_llm(), progress=False)
    report = write_report(tmp_path / "run", figures=False)
    assert report["planners"]["bs"] == "no plan"
    assert report["extras"]["bs"]["plan_quality"]["f1"] is None
    md = to_markdown(report)
    assert "| bs | no plan |" in md and "Plan quality of the LLM planner" not in md
