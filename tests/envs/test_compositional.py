"""The Level-3 (compositional) split: registered as its own split, solved by its experts in the
real sim, and compositional on the shipped library (no seen task's demos hold an expert plan's
skill tokens, the seen demos together do)."""

from __future__ import annotations

import pytest

from dr_core.envs import SPLITS, make_env, task_info, task_names
from dr_core.envs.mujoco.tasks import get_task_class
from dr_core.envs.mujoco.tasks.compositional import LEVEL3_TASKS
from dr_core.evaluation.exceptions import EvalError
from dr_core.evaluation.protocol import resolve_tasks
from dr_core.evaluation.quality import _one_task_cover
from dr_core.retrieve import coverage_tokens

L3 = [cls.name for cls in LEVEL3_TASKS]


def test_level3_is_a_split_of_its_own():
    assert "unseen_l3" in SPLITS
    assert task_names("unseen_l3") == L3 and len(L3) >= 8
    for other in ("seen", "unseen_l1", "unseen_l2"):
        assert not set(L3) & set(task_names(other)), other
    # "unseen" stays the AGNOSTOS protocol's Levels 1 and 2; "all" holds every task
    assert set(task_names("unseen")) == set(task_names("unseen_l1")) | set(task_names("unseen_l2"))
    assert set(L3) <= set(task_names("all"))
    for name in L3:
        info = task_info(name)
        assert (info.split, info.level, info.rlbench_name) == ("unseen", 3, None), name
        assert info.movable_objects and info.variation_count >= 1
    assert resolve_tasks("unseen_l3") == tuple(L3)
    with pytest.raises(EvalError, match="no Level-3 split.*unseen_l2"):
        resolve_tasks("unseen_l3", env="rlbench")


@pytest.mark.parametrize("name", L3)
def test_expert_solves_it_and_it_does_not_start_solved(name):
    env = make_env(name, render=False)
    for seed in (2, 3):
        descriptions, _ = env.reset(seed=seed)
        assert len(set(descriptions)) >= 3, f"{name}: one instruction, several phrasings"
        assert not env.success(), f"{name} seed {seed}: solved right after reset"
        waypoints = env.expert_waypoints()
        assert len(waypoints) <= env.task.max_steps
        first_stage_done = False
        for wp in waypoints:
            _, _, term = env.step(wp.as_action())
            assert env.last_step_info.ok, f"{name} seed {seed}: {env.last_step_info.message}"
            # success is the final composed state: the first stage alone does not reach it
            assert first_stage_done or not term, f"{name} seed {seed}: solved at {wp.note!r}"
            first_stage_done = first_stage_done or wp.note == "retreat"
        assert first_stage_done, f"{name}: the expert has one stage"
        assert env.success(), f"{name} seed {seed}: the expert did not solve it"
    env.close()


def test_a_press_before_the_first_stage_does_not_count():
    env = make_env("put_block_in_bin_then_press_button", render=False)
    env.reset(seed=0)
    task = get_task_class("put_block_in_bin_then_press_button")()
    task_vars: dict = {}
    task.on_reset(env.sim, task_vars)
    env.sim.set_joint_value("green_button_joint", -0.011)  # held down, no block in the bin yet
    task.on_tick(env.sim, task_vars)
    assert task_vars["pressed_after"] is False
    env.close()


@pytest.fixture(scope="module")
def shipped():
    from dr_core.data.paths import default_library_path
    from dr_core.run_config import RunConfig
    from dr_core.workspace import Workspace

    ws = Workspace(str(default_library_path()), RunConfig(planner="expert"))
    seen: dict[str, set[str]] = {}
    for d in ws.demos():
        seen.setdefault(d.task, set()).update(coverage_tokens(d.skills))
    assert set(seen) <= set(task_names("seen"))
    return ws, seen


@pytest.mark.parametrize("name", L3)
def test_no_seen_task_holds_the_plan_and_the_seen_demos_together_do(name, shipped):
    ws, seen = shipped
    union = set().union(*seen.values())
    for seed in (0, 1):
        plan = coverage_tokens(ws.expert_plan(name, seed))
        assert not _one_task_cover(plan, seen), f"{name}: one seen task's demos hold {sorted(plan)}"
        assert plan <= union, f"{name}: no seen demo holds {sorted(plan - union)}"
