"""The RLBench adapter against a stand-in ``rlbench`` package that follows RLBench 1.2's API
(Environment(action_mode, obs_config, headless).launch(), get_task, reset, step, get_demos,
reset_to_demo, shutdown): call order and the action / observation conversions."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from dr_core.decompose.importers.rlbench_images import world_to_pixels
from dr_core.decompose.importers.rlbench_pickle import RLBenchDemo
from dr_core.envs.agnostos import (
    AGNOSTOS_SEEN,
    AGNOSTOS_UNSEEN_L1,
    AGNOSTOS_UNSEEN_L2,
    agnostos_split,
    agnostos_tasks,
)
from dr_core.envs.base import Env, FailureReason
from dr_core.envs.exceptions import EnvError, UnknownTaskError
from dr_core.envs.rlbench_adapter import (
    RLBenchEnv,
    RLBenchEnvConfig,
    RLBenchNotInstalledError,
    load_rlbench,
    task_class_name,
    to_rlbench_action,
)
from tests.rlbench_fixture import intrinsics, write_episode

SIZE = 32
K = intrinsics(SIZE)
CUP = np.array([0.25, 0.05, 0.8])
CAM_T = np.eye(4)
CAM_T[:3, :3] = np.diag([1.0, -1.0, -1.0])
CAM_T[:3, 3] = CUP + [0, 0, 1.0]  # straight above the cup: it lands on the principal point
CUP_ID, ROBOT_ID, TABLE_ID = 55, 12, 3


def _observation(pose_xyzw, gripper_open=1.0, moving=True):
    ids = np.full((SIZE, SIZE), TABLE_ID)
    depth = np.full((SIZE, SIZE), 1.5)
    u, v, z = world_to_pixels(CUP[None], K, CAM_T)[0]
    u, v = int(round(u)), int(round(v))
    ids[v - 2 : v + 3, u - 2 : u + 3] = CUP_ID
    depth[v - 2 : v + 3, u - 2 : u + 3] = z
    ids[0:3, 0:3] = ROBOT_ID
    obs = types.SimpleNamespace(
        gripper_pose=np.asarray(pose_xyzw, dtype=float),
        gripper_open=gripper_open,
        joint_positions=np.zeros(7),
        joint_velocities=np.full(7, 0.5 if moving else 0.0),
        misc={
            "front_camera_intrinsics": K,
            "front_camera_extrinsics": CAM_T,
            "front_camera_near": 0.01,
            "front_camera_far": 4.0,
        },
        front_rgb=np.full((SIZE, SIZE, 3), 90, np.uint8),
        front_depth=depth.astype(np.float32),  # metres: the adapter asks depth_in_meters=True
        front_mask=ids.astype(np.float32),  # one channel of handles: masks_as_one_channel=True
    )
    for cam in ("left_shoulder", "right_shoulder", "overhead", "wrist"):
        for kind in ("rgb", "depth", "mask"):
            setattr(obs, f"{cam}_{kind}", None)
    return obs


HOME = [0.3, 0.0, 1.2, 1.0, 0.0, 0.0, 0.0]


@pytest.fixture
def fake_rlbench(monkeypatch):
    """Install a stand-in rlbench package; returns its call log."""
    calls: list[tuple] = []

    class InvalidActionError(Exception):
        pass

    class CameraConfig:
        def __init__(self):
            self.rgb = self.depth = self.mask = self.point_cloud = True
            self.image_size = (128, 128)
            self.masks_as_one_channel = False
            self.depth_in_meters = False

        def set_all(self, value):
            self.rgb = self.depth = self.mask = self.point_cloud = value

    class ObservationConfig:
        def __init__(self):
            for cam in ("left_shoulder", "right_shoulder", "overhead", "wrist", "front"):
                setattr(self, f"{cam}_camera", CameraConfig())

        def set_all(self, value):
            calls.append(("ObservationConfig.set_all", value))

    class EndEffectorPoseViaPlanning:
        pass

    class Discrete:
        pass

    class MoveArmThenGripper:
        def __init__(self, arm_action_mode, gripper_action_mode):
            self.arm_action_mode, self.gripper_action_mode = arm_action_mode, gripper_action_mode

    class TaskEnvironment:
        def __init__(self, task_cls):
            self.task_cls = task_cls

        def variation_count(self):
            return 3

        def set_variation(self, v):
            calls.append(("set_variation", v))

        def reset(self):
            calls.append(("reset",))
            return ["close the jar", "screw the lid on"], _observation(HOME)

        def reset_to_demo(self, demo):
            calls.append(("reset_to_demo", demo))
            return ["close the jar"], _observation(HOME)

        def step(self, action):
            calls.append(("step", np.asarray(action).copy()))
            if action[2] < 0.5:
                raise InvalidActionError("Target is outside of workspace.")
            if action[2] > 5:
                raise RuntimeError("simulator crashed")
            reward = 1.0 if action[7] == 0.0 else 0.0
            return _observation(list(action[:7]), gripper_open=action[7]), reward, reward >= 1

        def get_demos(self, amount, live_demos=False):
            calls.append(("get_demos", amount, live_demos))
            poses = [HOME] * 3 + [[0.25, 0.05, 0.9, 1, 0, 0, 0]] * 3 + [[0.25, 0.05, 1.0, 1, 0, 0, 0]] * 3
            grip = [1.0] * 5 + [0.0] * 4
            moving = [True, True, False, False, True, True, True, False, False]
            return [
                [_observation(p, g, m) for p, g, m in zip(poses, grip, moving, strict=True)]
                for _ in range(amount)
            ]

    class Environment:
        def __init__(self, action_mode, dataset_root="", obs_config=None, headless=False):
            calls.append(("Environment", action_mode, obs_config, headless))

        def launch(self):
            calls.append(("launch",))

        def get_task(self, task_cls):
            calls.append(("get_task", task_cls.__name__))
            return TaskEnvironment(task_cls)

        def shutdown(self):
            calls.append(("shutdown",))

    tasks = types.ModuleType("rlbench.tasks")
    tasks.CloseJar = type("CloseJar", (), {})
    tasks.StackBlocks = type("StackBlocks", (), {})
    modules = {
        "rlbench": types.ModuleType("rlbench"),
        "rlbench.environment": types.ModuleType("rlbench.environment"),
        "rlbench.observation_config": types.ModuleType("rlbench.observation_config"),
        "rlbench.action_modes": types.ModuleType("rlbench.action_modes"),
        "rlbench.action_modes.action_mode": types.ModuleType("rlbench.action_modes.action_mode"),
        "rlbench.action_modes.arm_action_modes": types.ModuleType("rlbench.action_modes.arm_action_modes"),
        "rlbench.action_modes.gripper_action_modes": types.ModuleType(
            "rlbench.action_modes.gripper_action_modes"
        ),
        "rlbench.tasks": tasks,
    }
    modules["rlbench.environment"].Environment = Environment
    modules["rlbench.observation_config"].ObservationConfig = ObservationConfig
    modules["rlbench.action_modes.action_mode"].MoveArmThenGripper = MoveArmThenGripper
    modules["rlbench.action_modes.arm_action_modes"].EndEffectorPoseViaPlanning = EndEffectorPoseViaPlanning
    modules["rlbench.action_modes.gripper_action_modes"].Discrete = Discrete
    for name, mod in modules.items():
        monkeypatch.setitem(sys.modules, name, mod)
    return calls


NAMES = {CUP_ID: "cup", ROBOT_ID: "Panda_link7"}


def _env(**kw):
    return RLBenchEnv("close_jar", RLBenchEnvConfig(object_names=NAMES, cameras=("front",), **kw))


def test_missing_rlbench_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "rlbench", None)
    with pytest.raises(RLBenchNotInstalledError) as e:
        load_rlbench()
    msg = str(e.value)
    for needle in (
        "CoppeliaSim",
        "PyRep",
        "pip install git+https://github.com/stepjam/RLBench.git",
        "xvfb-run",
    ):
        assert needle in msg
    with pytest.raises(RLBenchNotInstalledError):
        RLBenchEnv("close_jar")


def test_agnostos_task_lists():
    assert (len(AGNOSTOS_SEEN), len(AGNOSTOS_UNSEEN_L1), len(AGNOSTOS_UNSEEN_L2)) == (18, 13, 10)
    assert len(set(agnostos_tasks())) == 41
    assert agnostos_split("stack_cups") == ("seen", None)
    assert agnostos_split("lamp_on") == ("unseen", 1)
    assert agnostos_split("water_plants") == ("unseen", 2)
    assert agnostos_tasks(level=2) == AGNOSTOS_UNSEEN_L2
    with pytest.raises(UnknownTaskError, match="seen: close_jar"):
        agnostos_split("make_coffee")
    assert task_class_name("put_rubbish_in_bin") == "PutRubbishInBin"


def test_launch_uses_move_arm_then_gripper_with_planning_and_discrete(fake_rlbench):
    env = _env()
    kinds = [c[0] for c in fake_rlbench]
    assert kinds == ["ObservationConfig.set_all", "Environment", "launch", "get_task"]
    _, action_mode, obs_config, headless = fake_rlbench[1]
    assert type(action_mode).__name__ == "MoveArmThenGripper"
    assert type(action_mode.arm_action_mode).__name__ == "EndEffectorPoseViaPlanning"
    assert type(action_mode.gripper_action_mode).__name__ == "Discrete"
    assert headless is True
    assert obs_config.front_camera.depth_in_meters and obs_config.front_camera.masks_as_one_channel
    assert fake_rlbench[3] == ("get_task", "CloseJar")
    assert isinstance(env, Env)
    assert env.task.split == "seen" and env.task.variation_count == 3


def test_reset_step_success_close_in_order_with_conversions(fake_rlbench):
    with _env() as env:
        descriptions, obs = env.reset(seed=3, variation=2)
        assert descriptions == ["close the jar", "screw the lid on"]
        # RLBench's xyzw (1, 0, 0, 0) is our wxyz (0, 1, 0, 0).
        np.testing.assert_allclose(obs.gripper_pose.quat_wxyz, (0, 1, 0, 0), atol=1e-12)
        assert obs.gripper_open is True
        # Named objects only (the robot link is excluded by the user's map), from mask + depth.
        assert set(obs.objects) == {"cup", "Panda_link7"}
        np.testing.assert_allclose(obs.objects["cup"].position, CUP, atol=1e-6)
        assert obs.segmentation_names[0] == "background"
        assert obs.mask("front", "cup").sum() == 25
        assert obs.cameras["front"].depth.dtype == np.float32

        quat_wxyz = (0.0, 0.0, 1.0, 0.0)
        obs, reward, terminate = env.step(((0.25, 0.05, 0.9), quat_wxyz, True))
        sent = fake_rlbench[-1][1]
        np.testing.assert_allclose(sent, [0.25, 0.05, 0.9, 0.0, 1.0, 0.0, 0.0, 1.0])  # xyzw + open
        assert (reward, terminate, env.success()) == (0.0, False, False)
        assert env.last_step_info.ok and env.last_step_info.position_error_m < 1e-9
        obs, reward, terminate = env.step(((0.25, 0.05, 0.85), quat_wxyz, False))
        assert (reward, terminate, env.success()) == (1.0, True, True)
        np.testing.assert_allclose(obs.gripper_pose.quat_wxyz, quat_wxyz, atol=1e-12)
    kinds = [c[0] for c in fake_rlbench]
    assert kinds[4:] == ["set_variation", "reset", "step", "step", "shutdown"]
    assert fake_rlbench[4] == ("set_variation", 2)


def test_looked_up_names_skip_the_robot_and_the_room(fake_rlbench):
    lookup = {CUP_ID: "cup", ROBOT_ID: "Panda_link7_visual", TABLE_ID: "diningTable"}.get
    env = RLBenchEnv("close_jar", RLBenchEnvConfig(object_names=lookup, cameras=("front",)))
    _, obs = env.reset()
    assert set(obs.objects) == {"cup"} and obs.segmentation_names == ("background", "cup")


def test_planning_failure_ends_the_episode_and_is_reported(fake_rlbench):
    env = _env()
    _, obs0 = env.reset()
    obs, reward, terminate = env.step(((0.2, 0.0, 0.1), (1, 0, 0, 0), True))
    assert (reward, terminate) == (0.0, True) and obs == obs0
    info = env.last_step_info
    assert not info.ok and info.failure is FailureReason.UNREACHABLE
    assert "outside of workspace" in info.message
    with pytest.raises(RuntimeError, match="crashed"):  # other errors are not hidden
        env.step(((0.2, 0.0, 9.0), (1, 0, 0, 0), True))


def test_ignore_collisions_adds_a_ninth_value():
    a = to_rlbench_action(((0.1, 0.2, 0.3), (1, 0, 0, 0), False), ignore_collisions=True)
    np.testing.assert_allclose(a, [0.1, 0.2, 0.3, 0, 0, 0, 1, 0, 1])


def test_bad_inputs_name_what_is_valid(fake_rlbench):
    with pytest.raises(UnknownTaskError, match="no task 'make_coffee'.*AGNOSTOS tasks: close_jar"):
        RLBenchEnv("make_coffee", RLBenchEnvConfig())
    with pytest.raises(EnvError, match="valid: left_shoulder"):
        RLBenchEnvConfig(cameras=("side",))
    env = _env()
    with pytest.raises(EnvError, match="reset"):
        env.step(((0.2, 0.0, 1.0), (1, 0, 0, 0), True))
    with pytest.raises(EnvError, match="variations 0..2"):
        env.reset(variation=3)
    env.close()
    with pytest.raises(EnvError, match="closed"):
        env.reset()


def test_get_demos_become_library_records(fake_rlbench):
    env = _env()
    demos = env.get_demos(2, seed=5)
    assert ("get_demos", 2, True) in fake_rlbench
    assert len(demos) == 2 and demos[0].instruction == "close the jar"
    d = demos[0]
    assert d.keyframes[0].frame == 0 and d.num_segments >= 2
    assert "cup" in d.keyframes[0].scene
    np.testing.assert_allclose(d.keyframes[0].scene["cup"].position, CUP, atol=1e-6)
    grasp = [k for k in d.segments if not k.gripper_open]
    assert grasp and grasp[0].action.discrete[6] == 0
    assert d.keyframes[1].images["front"].shape == (SIZE, SIZE, 3)


def test_reset_to_a_stored_episode_loads_it_through_the_safe_unpickler(fake_rlbench, tmp_path):
    ep = write_episode(tmp_path / "episode0")
    env = _env()
    env.reset(state={"episode": str(ep.path)})
    call = [c for c in fake_rlbench if c[0] == "reset_to_demo"][0]
    assert isinstance(call[1], RLBenchDemo) and len(call[1]) == len(ep.gripper_open)
    saved = np.random.get_state()
    call[1].restore_state()  # RLBench calls this; it only sets numpy's RNG state
    np.random.set_state(saved)
    with pytest.raises(EnvError, match="'episode' or 'rlbench_demo'"):
        env.reset(state={"path": "x"})


def test_make_env_dispatches_to_the_rlbench_adapter(monkeypatch):
    from dr_core.envs import make_env
    from dr_core.envs.rlbench_adapter import RLBenchNotInstalledError

    monkeypatch.setitem(sys.modules, "rlbench", None)  # as on a machine without RLBench
    with pytest.raises(RLBenchNotInstalledError, match="CoppeliaSim"):
        make_env("close_jar", "rlbench")
    with pytest.raises(Exception, match="valid: mujoco, rlbench"):
        make_env("close_jar", "gazebo")
