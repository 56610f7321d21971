"""The task suite: registry, seeded resets, pure success predicates, experts, saved states."""

from __future__ import annotations

import numpy as np
import pytest

from dr_core.envs import SPLITS, UnknownTaskError, list_tasks, make_env, task_info, task_names
from dr_core.envs.exceptions import EnvError, StateError


def test_registry_mirrors_agnostos_splits():
    seen, l1, l2 = task_names("seen"), task_names("unseen_l1"), task_names("unseen_l2")
    assert len(task_names("all")) >= 16
    assert len(seen) >= 8 and len(l1) + len(l2) >= 8 and l1 and l2
    assert set(task_names("unseen")) == set(l1) | set(l2)
    for info in list_tasks():
        assert info.variation_count >= 1 and info.objects
        assert set(info.movable_objects) <= set(info.objects)
        assert (info.level is None) == (info.split == "seen")
    # RLBench names where a counterpart exists
    assert {"open_drawer", "stack_blocks", "push_buttons", "turn_tap", "close_drawer"} <= set(task_names())


def test_shared_names_keep_the_agnostos_split_and_level():
    from dr_core.envs.agnostos import (
        AGNOSTOS_SEEN,
        AGNOSTOS_UNSEEN_L1,
        AGNOSTOS_UNSEEN_L2,
        agnostos_split,
    )

    ours = set(task_names())
    assert len(ours & set(AGNOSTOS_SEEN)) >= 16
    assert len(ours & set(AGNOSTOS_UNSEEN_L1)) >= 11 and len(ours & set(AGNOSTOS_UNSEEN_L2)) >= 6
    assert len(task_names("unseen_l1")) >= 11 and len(task_names("unseen_l2")) >= 9
    for name in ours & set(AGNOSTOS_SEEN + AGNOSTOS_UNSEEN_L1 + AGNOSTOS_UNSEEN_L2):
        info = task_info(name)
        assert (info.split, info.level) == agnostos_split(name), name
        assert info.rlbench_name == name
        descriptions, _ = make_env(name, render=False).reset(seed=0)
        assert len(set(descriptions)) >= 3, f"{name}: instruction templates need several phrasings"


def test_unknown_task_names_list_the_valid_ones():
    with pytest.raises(UnknownTaskError, match=f"Valid tasks: {task_names()[0]}") as e:
        task_info("open_drawr")
    assert "open_drawer" in str(e.value)  # the close match
    with pytest.raises(UnknownTaskError, match="valid: " + ", ".join(SPLITS)):
        task_names("held_out")
    with pytest.raises(UnknownTaskError):
        make_env("make_coffee")


def test_registry_needs_no_mujoco():
    import subprocess
    import sys

    code = "import sys; from dr_core.envs import list_tasks; list_tasks(); print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("name", task_names())
def test_reset_step_success_and_expert(name):
    env = make_env(name, render=False)
    for seed in (0, 1):
        descriptions, obs = env.reset(seed=seed)
        assert descriptions and all(isinstance(d, str) and d for d in descriptions)
        assert set(obs.objects) == set(env.task.objects)
        assert obs.gripper_open == env.task.initial_gripper_open
        assert not env.success(), "a task must not start solved"
        waypoints = env.expert_waypoints()
        assert len(waypoints) <= env.task.max_steps
        reward, term = 0.0, False
        for wp in waypoints:
            obs, reward, term = env.step(wp.as_action())
            assert env.last_step_info.ok, f"{name} seed {seed}: {env.last_step_info.message}"
        assert env.success() and reward == 1.0 and term, f"{name} seed {seed}: expert did not solve the task"
    env.close()


def test_reset_is_deterministic_in_seed_and_variation():
    env = make_env("stack_blocks", render=False)
    _, a = env.reset(seed=7, variation=2)
    _, b = env.reset(seed=7, variation=2)
    _, c = env.reset(seed=8, variation=2)
    pos = lambda o: np.array([s.position for s in o.objects.values()])  # noqa: E731
    assert np.allclose(pos(a), pos(b))
    assert not np.allclose(pos(a), pos(c))
    with pytest.raises(EnvError, match="variations 0..5"):
        env.reset(seed=0, variation=6)


def test_saved_state_restores_scene_and_latches():
    env = make_env("push_buttons_in_order", render=False)
    env.reset(seed=3, variation=0)
    state = env.get_state()
    wps = env.expert_waypoints()
    for wp in wps[:2]:
        env.step(wp.as_action())
    mid = env.get_state()
    assert mid["task_vars"]["press_order"] == ["red_button"]
    _, obs = env.reset(state=state)
    assert env.task_vars == {} and not env.success()
    assert (
        obs.objects == make_env("push_buttons_in_order", render=False).reset(seed=3, variation=0)[1].objects
    )
    env.reset(state=mid)
    for wp in wps[2:]:
        env.step(wp.as_action())
    assert env.success()
    import json

    json.dumps(state)  # JSON-ready, so the store can keep it


def test_state_of_another_task_is_refused():
    a, b = make_env("open_drawer", render=False), make_env("close_drawer", render=False)
    a.reset(seed=0)
    with pytest.raises(StateError, match="open_drawer"):
        b.reset(state=a.get_state())
    with pytest.raises(StateError, match="version"):
        b.reset(state={"task": "close_drawer"})


def test_bad_env_arguments_name_the_valid_values():
    with pytest.raises(EnvError, match="front, wrist, overhead, left_shoulder, right_shoulder"):
        make_env("open_drawer", cameras=("side",))
    with pytest.raises(EnvError, match="image_size"):
        make_env("open_drawer", image_size=(4, 4))
    with pytest.raises(EnvError, match="mujoco"):
        make_env("open_drawer", backend="coppeliasim")


def test_task_declarations_are_checked_when_defined():
    from dr_core.envs.mujoco.tasks.pick_place_framework import Item, PickPlace, platform_site

    with pytest.raises(EnvError, match=r"goal \(1, 0, 0\) is out of range; items 0\.\.0, sites 0\.\.0"):

        class _BadGoal(PickPlace):
            items = (Item("cube", "box", (0.02, 0.02, 0.02), "red"),)
            sites = (platform_site("pad", 0.05, 0.05, 0.01, "grey", radius=0.08, inner=(0.02, 0.02)),)
            goals = ((1, 0, 0),)

    from dr_core.envs.mujoco.tasks.base import Task

    with pytest.raises(EnvError, match="takes them from dr_core.envs.agnostos"):

        class _Restated(Task):
            name = "close_jar"
            split = "seen"


def test_splits_and_names_resolve_in_order_without_repeats():
    from dr_core.envs import resolve_tasks

    both = resolve_tasks("unseen, unseen_l3")
    assert both == task_names("unseen") + task_names("unseen_l3") and len(both) == 35
    mixed = resolve_tasks(["close_jar", "seen"])
    assert mixed[0] == "close_jar" and sorted(mixed) == sorted(task_names("seen"))
    with pytest.raises(
        UnknownTaskError, match=r"unknown task or split 'unsen'; splits: seen.*Did you mean 'unseen'"
    ):
        resolve_tasks("unsen")
