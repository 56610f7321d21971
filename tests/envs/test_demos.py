"""Expert demos: one keyframe per waypoint, o_0 first, actions encoded without clipping."""

from __future__ import annotations

import numpy as np
import pytest

from dr_core.decompose.keyframes import discover_keyframes
from dr_core.envs import make_env, task_names
from dr_core.envs.demos import DenseRecorder, collect_demo
from dr_core.envs.mujoco import SUITE_BOUNDS_MAX, SUITE_BOUNDS_MIN, suite_codec


@pytest.mark.parametrize("name", task_names())
def test_demo_structure_for_every_task(name):
    env = make_env(name, render=False)
    rec = collect_demo(env, seed=0, cameras=())
    demo = rec.demo
    fresh = make_env(name, render=False)
    fresh.reset(seed=rec.seed, variation=rec.variation)
    n_wp = len(fresh.expert_waypoints())
    assert demo.keyframes[0].frame == 0 and demo.keyframes[0].action is None
    assert demo.num_segments == n_wp
    assert 30 <= rec.dense_frames <= 300
    codec = suite_codec()
    for kf in demo.segments:
        a = kf.action
        assert codec.is_inside(a.position), (
            f"{name}: {a.position} outside {SUITE_BOUNDS_MIN}..{SUITE_BOUNDS_MAX}"
        )
        assert a.discrete == codec.encode(a.position, a.quat_wxyz, a.gripper_open)
        assert a.gripper_open == kf.gripper_open
        assert np.allclose(a.position, kf.gripper_pose.position)
    assert demo.instruction == rec.descriptions[0]
    assert set(demo.keyframes[0].scene) == set(env.task.objects)


def test_replaying_keyframe_actions_solves_the_task():
    env = make_env("put_block_in_bin", render=False)
    rec = collect_demo(env, seed=4, cameras=())
    env.reset(state=rec.initial_state)
    for action in rec.demo.actions:
        env.step(action)
        assert env.last_step_info.ok, env.last_step_info.message
    assert env.success()


def test_decoded_discrete_actions_still_solve_a_pick():
    """The LLM sees only the 7 ints: the voxel-centre poses must be good enough."""
    env = make_env("pick_and_lift", render=False)
    rec = collect_demo(env, seed=2, cameras=())
    env.reset(state=rec.initial_state)
    codec = suite_codec()
    for action in rec.demo.actions:
        env.step(codec.decode_action(action.discrete))
    assert env.success()


def test_get_demos_and_determinism():
    env = make_env("push_buttons", render=False)
    a = env.get_demos(2, seed=10, cameras=())
    b = env.get_demos(2, seed=10, cameras=())
    assert [d.id for d in a] == ["push_buttons-s00010", "push_buttons-s00011"]
    assert [d.variation for d in a] == [0, 1]
    assert [k.action for k in a[0].segments] == [k.action for k in b[0].segments]


def test_recorder_gives_one_stop_per_arrival():
    rec = DenseRecorder(record_every=2)
    assert rec.traj.states == []
    with pytest.raises(ValueError):
        DenseRecorder(record_every=0)
    # the keyframe rule on what the recorder emits: moving frames, then two rest frames
    g = [True] * 12
    v = [[1.0]] * 5 + [[0.0]] * 2 + [[1.0]] * 3 + [[0.0]] * 2
    assert discover_keyframes(g, v) == [5, 11]
