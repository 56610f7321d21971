"""LeRobot datasets for the tests, written by lerobot's own writer (through the bridge) from
the MuJoCo suite: real parquet, real mp4.

``write_sim_dataset`` records expert episodes densely, the way a teleoperated robot would be
recorded (every sampled frame, end-effector pose, gripper, joints and a camera image), with no
segmentation, no labels and no object positions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dr_core.data.lerobot import LeRobotBridge
from dr_core.envs.demos import collect_demo
from dr_core.envs.mujoco.env import MujocoEnv

STATE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz", "gripper"] + [f"joint_{i}" for i in range(7)]
FPS = 25  # the recorder samples a moving arm every 2 control ticks of 0.02 s


@dataclass(frozen=True)
class SimEpisode:
    task: str
    seed: int
    instruction: str
    keyframes: tuple[int, ...]  # the builder's keyframes in the dense recording (without o_0)
    labels: tuple[str, ...]  # the ground-truth annotator's labels, when the demo was labelled
    frames: int


def features(size: tuple[int, int] = (64, 64), state_dtype: str = "float32") -> dict:
    return {
        "observation.state": {"dtype": state_dtype, "shape": [len(STATE_NAMES)], "names": STATE_NAMES},
        "action": {"dtype": state_dtype, "shape": [len(STATE_NAMES)], "names": STATE_NAMES},
        "observation.images.front": {
            "dtype": "video",
            "shape": [size[1], size[0], 3],
            "names": ["height", "width", "channels"],
        },
    }


def record(task: str, seed: int, size: tuple[int, int] = (64, 64)):
    """The dense state/image stream of one expert episode, and what the builder made of it."""
    from dr_core.decompose.annotation import annotate_with_ground_truth

    env = MujocoEnv(task, cameras=("front",), image_size=size, images=("rgb",))
    rec = collect_demo(env, seed, cameras=("front",))
    labelled = annotate_with_ground_truth(rec.demo, env.task.movable_objects).demo
    states, images = [], []
    for state, opened in zip(rec.trajectory.states, rec.trajectory.gripper_open, strict=True):
        env.sim.set_physics_state(state)
        env.controller.gripper_open = opened
        obs = env.observe(render=True)
        p = obs.gripper_pose
        states.append([*p.position, *p.quat_wxyz, float(opened), *obs.joint_positions[:7]])
        images.append(obs.rgb("front"))
    arrays = {
        "observation.state": np.asarray(states, dtype=np.float32),
        "action": np.asarray(states[1:] + states[-1:], dtype=np.float32),
        "observation.images.front": np.stack(images),
    }
    episode = SimEpisode(
        task=task,
        seed=seed,
        instruction=rec.demo.instruction,
        keyframes=rec.keyframe_frames,
        labels=tuple(str(s) for s in labelled.skills),
        frames=len(states),
    )
    return arrays, episode


def write_dataset(
    root: Path,
    episodes: Sequence[tuple[dict, str]],
    feats: dict,
    *,
    fps: int = FPS,
    subtasks: list[str] | None = None,
) -> Path:
    """Write (arrays, task) episodes with lerobot's LeRobotDataset.create / add_frame."""
    with LeRobotBridge() as bridge:
        bridge.request(
            "create",
            root=str(root),
            repo_id=f"local/{root.name}",
            fps=fps,
            features=feats,
            robot_type="panda",
        )
        for i, (arrays, task) in enumerate(episodes):
            path = bridge.scratch(f"ep{i}")
            np.savez(path, **arrays)
            bridge.request("add_episode", path=path, task=task)
        bridge.request("finalize", subtasks=subtasks)
    return root


def write_sim_dataset(root: Path, runs: Sequence[tuple[str, int]], size: tuple[int, int] = (64, 64)):
    """A dataset of expert episodes of ``runs`` ((task, seed) pairs); returns (root, episodes)."""
    recorded = [record(task, seed, size) for task, seed in runs]
    write_dataset(root, [(a, e.instruction) for a, e in recorded], features(size))
    return root, [e for _, e in recorded]
