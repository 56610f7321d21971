"""Control: IK along a Cartesian path, settle, clear failure reasons, workspace clipping."""

from __future__ import annotations

import time

import numpy as np
import pytest

import dr_core.envs  # noqa: F401  (selects the headless GL backend before mujoco loads)

pytest.importorskip("mujoco")

from dr_core.envs import FailureReason, make_env  # noqa: E402
from dr_core.envs.mujoco.control import ArmController, path_profile, slerp  # noqa: E402
from dr_core.envs.mujoco.expert import DOWN_WXYZ, top_down  # noqa: E402
from dr_core.envs.mujoco.scene import Sim, build_model  # noqa: E402


@pytest.fixture(scope="module")
def env():
    e = make_env("pick_and_lift", render=False)
    yield e
    e.close()


def test_move_reaches_target_quickly(env):
    env.reset(seed=0)
    t = time.perf_counter()
    obs, reward, term = env.step(((0.45, 0.1, 0.25), top_down(0.3), True))
    wall = time.perf_counter() - t
    info = env.last_step_info
    assert info.ok, info.message
    assert np.linalg.norm(np.array(obs.gripper_pose.position) - (0.45, 0.1, 0.25)) < 0.008
    assert not term and reward == 0.0
    assert wall < 5.0  # a few control ticks, not a stall (with slack for a busy machine)


def test_unreachable_target_fails_without_moving(env):
    env.reset(seed=0)
    before = env.sim.ee_pose()[0]
    t = time.perf_counter()
    env.step(((0.95, 0.45, 0.9), DOWN_WXYZ, True))
    assert time.perf_counter() - t < 8.0  # bounded: IK gives up, it never hangs
    info = env.last_step_info
    assert not info.ok and info.failure is FailureReason.UNREACHABLE
    assert "IK" in info.message or "joint jump" in info.message
    assert np.allclose(env.sim.ee_pose()[0], before, atol=1e-3)


def test_target_inside_the_table_is_a_collision(env):
    env.reset(seed=0)
    obs, _, term = env.step(((0.45, 0.0, 0.01), DOWN_WXYZ, True))
    info = env.last_step_info
    assert info.failure is FailureReason.COLLISION and "table" in info.message
    assert term


def test_out_of_workspace_target_is_clipped_and_reported(env):
    env.reset(seed=0)
    env.step(((0.4, 0.0, 1.4), DOWN_WXYZ, True))
    info = env.last_step_info
    assert info.clipped and info.requested_position[2] == 1.4
    assert info.executed_position[2] < 1.0
    assert "clipped" in info.message


def test_malformed_action_is_an_invalid_action(env):
    env.reset(seed=0)
    env.step(((0.4, 0.0), DOWN_WXYZ, True))
    assert env.last_step_info.failure is FailureReason.INVALID_ACTION
    assert "position" in env.last_step_info.message


def test_step_before_reset_says_so():
    from dr_core.envs import EnvError

    e = make_env("push_buttons", render=False)
    with pytest.raises(EnvError, match="reset"):
        e.step(((0.4, 0, 0.3), DOWN_WXYZ, True))


def test_dls_fallback_reaches_the_same_target():
    sim = Sim(build_model([]))
    ctrl = ArmController(sim, ik="dls")
    q = ctrl.solve_home((0.3, 0.0, 0.35), DOWN_WXYZ)
    ctrl.set_home(q, True)
    sim.forward()
    info = ctrl.move_to(np.array([0.5, -0.15, 0.2]), np.array(top_down(-0.5)))
    assert info.ok and info.ik_solver == "dls", info.message
    assert np.linalg.norm(sim.ee_pose()[0] - (0.5, -0.15, 0.2)) < 0.008


def test_unknown_ik_solver_lists_the_valid_ones():
    with pytest.raises(ValueError, match="mink"):
        ArmController(Sim(build_model([])), ik="ccd")


def test_path_profile_and_slerp():
    s = path_profile(20, 4)
    assert s[-1] == pytest.approx(1.0) and np.all(np.diff(s) > 0)
    q = slerp(np.array([1.0, 0, 0, 0]), np.array([0.0, 0, 0, 1]), 0.5)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert q[0] == pytest.approx(q[3])
