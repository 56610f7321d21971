"""Write a small synthetic dataset in RLBench's on-disk format (for the tests and the docs).

Each episode is a pick-and-place of a ``red_block`` (mask id 83) onto a ``green_target`` (91)
seen by a ``front`` and an ``overhead`` camera with PyRep-style intrinsics (negative focal
lengths) and camera -> world extrinsics in ``misc``; depth is packed in 24-bit RGB, masks are
handle-coded RGB, the pickles name RLBench's classes. At frame 0 the block projects exactly onto
both principal points and the target onto a whole pixel of the overhead camera, so the expected
object positions are known exactly.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.decompose.importers.rlbench_images import encode_depth_png, encode_mask_png, world_to_pixels
from dr_core.decompose.importers.rlbench_pickle import RLBenchDemo, RLBenchObservation, dumps_rlbench

BLOCK_ID, TARGET_ID, TABLE_ID = 83, 91, 7
OBJECT_NAMES = {BLOCK_ID: "red_block", TARGET_ID: "green_target"}
NEAR, FAR = 0.01, 4.5
_DOWN = np.diag([1.0, -1.0, -1.0])  # camera looking straight down (world -z)
_FORWARD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looking along +x


@dataclass(frozen=True, kw_only=True)
class FixtureEpisode:
    """What was written for one episode, for tests to compare against."""

    path: Path
    task: str
    episode: int
    variation: int
    description: str
    positions: dict[str, tuple[float, float, float]]  # object name -> world position at frame 0
    gripper_open: np.ndarray  # (T,) open amounts
    joint_velocities: np.ndarray  # (T, 7)
    gripper_poses: np.ndarray  # (T, 7) xyz + xyzw


def intrinsics(size: int, fov_deg: float = 60.0) -> np.ndarray:
    """PyRep's K for a square sensor: negative focal lengths, principal point at size / 2."""
    f = -size / (2 * np.tan(np.radians(fov_deg) / 2))
    return np.array([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])


def _pose(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = pos
    return t


def _trajectory(block: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gripper positions, open amounts and joint speeds of a scripted pick-and-place."""
    home = np.array([0.25, 0.0, 1.4])
    above_b, above_t = block + [0, 0, 0.15], target + [0, 0, 0.2]
    legs = [  # (start, end, frames, gripper open after the leg)
        (home, above_b, 8, 1.0),
        (above_b, above_b, 4, 1.0),  # pause: a stop keyframe
        (above_b, block, 5, 1.0),
        (block, block, 3, 0.0),  # close
        (block, above_t, 9, 0.0),
        (above_t, above_t, 3, 1.0),  # open
        (above_t, home, 6, 1.0),
    ]
    pos, grip, speed = [], [], []
    for a, b, n, g in legs:
        for i in range(n):
            pos.append(a + (b - a) * (i + 1) / n)
            grip.append(g)
            speed.append(0.0 if np.allclose(a, b) else 0.6)
    pos = [home] + pos
    grip = [1.0] + grip
    speed = [0.0] + speed
    return np.array(pos), np.array(grip), np.array(speed)


def write_episode(
    path: str | Path,
    *,
    task: str = "stack_blocks",
    episode: int = 0,
    variation: int = 0,
    size: int = 32,
    seed: int = 0,
    protocol: int = 4,
    names_in_misc: bool = False,
) -> FixtureEpisode:
    """Write one RLBench-format episode folder at ``path``."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    path = Path(path)
    k = intrinsics(size)
    f = abs(k[0, 0])
    block = np.array([0.2 + rng.uniform(-0.05, 0.05), rng.uniform(-0.1, 0.1), 0.77])
    overhead_h = 1.2
    cam_over = _pose(_DOWN, block + [0, 0, overhead_h])
    cam_front = _pose(_FORWARD, block - [1.1, 0, 0])
    # The target sits on a whole overhead pixel (du, dv) away from the principal point:
    # x_c = (u - c) / k00, y_c = (v - c) / k11, world = C + R (z x_c, z y_c, z), R = diag(1, -1, -1).
    du, dv = 7, -5
    target = np.array([block[0] + overhead_h * du / -f, block[1] - overhead_h * dv / -f, block[2]])
    positions = {"red_block": tuple(block.tolist()), "green_target": tuple(target.tolist())}

    grip_pos, grip_open, speed = _trajectory(block, target)
    n = len(grip_pos)
    quat_xyzw = np.array([1.0, 0.0, 0.0, 0.0])  # gripper pointing down: 180 deg about x
    vel = np.outer(speed, np.linspace(0.5, 1.0, 7)) * rng.choice([-1.0, 1.0], size=7)
    cams = {"front": cam_front, "overhead": cam_over}

    observations = []
    for cam in cams:
        for kind in ("rgb", "depth", "mask"):
            (path / f"{cam}_{kind}").mkdir(parents=True, exist_ok=True)
    grasped = False
    for i in range(n):
        if grip_open[i] < 0.5 and not grasped and np.allclose(grip_pos[i], block):
            grasped = True
        if grasped and grip_open[i] > 0.5:
            grasped = False
            block = target + [0.0, 0.0, 0.04]  # dropped onto the target
        now_block = grip_pos[i] if grasped else block
        misc = {}
        for cam, t in cams.items():
            misc[f"{cam}_camera_intrinsics"] = k
            misc[f"{cam}_camera_extrinsics"] = t
            misc[f"{cam}_camera_near"] = NEAR
            misc[f"{cam}_camera_far"] = FAR
            ids = np.full((size, size), TABLE_ID, dtype=np.int64)
            depth = np.full((size, size), 3.0)
            for oid, p in ((TARGET_ID, target), (BLOCK_ID, now_block)):
                if cam == "front" and oid == TARGET_ID:
                    continue  # hidden behind the block from the front
                u, v, z = world_to_pixels(np.asarray(p)[None], k, t)[0]
                u, v = int(round(u)), int(round(v))
                r = 2
                if z <= 0 or not (r <= u < size - r and r <= v < size - r):
                    continue
                ids[v - r : v + r + 1, u - r : u + r + 1] = oid
                depth[v - r : v + r + 1, u - r : u + r + 1] = z
            rgb = np.zeros((size, size, 3), np.uint8)
            rgb[ids == BLOCK_ID] = (200, 30, 30)
            rgb[ids == TARGET_ID] = (30, 180, 30)
            rgb[ids == TABLE_ID] = (120, 100, 80)
            Image.fromarray(rgb).save(path / f"{cam}_rgb" / f"{i}.png", compress_level=1)
            Image.fromarray(encode_depth_png(depth, NEAR, FAR)).save(
                path / f"{cam}_depth" / f"{i}.png", compress_level=1
            )
            Image.fromarray(encode_mask_png(ids)).save(path / f"{cam}_mask" / f"{i}.png", compress_level=1)
        if names_in_misc:
            misc["object_names"] = dict(OBJECT_NAMES)
        observations.append(
            RLBenchObservation(
                gripper_pose=np.concatenate([grip_pos[i], quat_xyzw]),
                gripper_open=float(grip_open[i]),
                joint_positions=np.cumsum(vel[: i + 1], axis=0)[-1] * 0.05,
                joint_velocities=vel[i],
                gripper_joint_positions=np.array([0.04, 0.04]) * grip_open[i],
                task_low_dim_state=np.concatenate([block, target]),
                ignore_collisions=1.0,
                misc=misc,
                **{
                    f"{cam}_{kind}": None
                    for cam in ("left_shoulder", "right_shoulder", "wrist", "front", "overhead")
                    for kind in ("rgb", "depth", "mask", "point_cloud")
                },
            )
        )
    description = f"stack the red block on the green target (episode {episode})"
    demo = RLBenchDemo(observations, random_seed=np.random.RandomState(seed).get_state())
    (path / "low_dim_obs.pkl").write_bytes(dumps_rlbench(demo, protocol=protocol))
    (path / "variation_descriptions.pkl").write_bytes(
        pickle.dumps([description, "put the red block onto the green target"], protocol=protocol)
    )
    (path / "variation_number.pkl").write_bytes(pickle.dumps(variation, protocol=protocol))
    return FixtureEpisode(
        path=path,
        task=task,
        episode=episode,
        variation=variation,
        description=description,
        positions=positions,
        gripper_open=grip_open,
        joint_velocities=vel,
        gripper_poses=np.column_stack([grip_pos, np.tile(quat_xyzw, (n, 1))]),
    )


def write_dataset(
    root: str | Path,
    tasks: tuple[str, ...] = ("stack_blocks",),
    episodes: int = 2,
    size: int = 32,
    seed: int = 0,
    **kwargs: Any,
) -> list[FixtureEpisode]:
    """Write ``<root>/<task>/all_variations/episodes/episode<N>`` for each task and episode."""
    out = []
    for ti, task in enumerate(tasks):
        for e in range(episodes):
            p = Path(root) / task / "all_variations" / "episodes" / f"episode{e}"
            out.append(
                write_episode(
                    p, task=task, episode=e, variation=e % 2, size=size, seed=seed + 100 * ti + e, **kwargs
                )
            )
    return out
