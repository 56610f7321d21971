"""Write a skill library as a LeRobot dataset (format v3.0) with lerobot's own writer.

One LeRobot frame per keyframe o_0..o_K of a demo; one episode per demo; the demo's
instruction is the episode's task. Features:

- ``observation.state``: x, y, z, qw, qx, qy, qz, gripper_open, then the joint positions;
- ``action``: the pose and gripper of the next keyframe (the segment's action a_k), and
  ``action.discrete``: its 7 ints (the last frame holds its own pose);
- ``observation.images.<camera>``: the keyframe images, as video;
- ``subtask_index``: the skill label of the segment that starts at the frame, with the label
  texts in ``meta/subtasks.parquet`` (lerobot's subtask annotations; ``item["subtask"]``);
- ``dr.keyframe_frame``: the keyframe's frame in the demo's dense recording.

``meta/decompose_recompose.json`` keeps what LeRobot has no field for (demo ids, task names,
variations, object positions, the action codec and the task metadata), so that
``dr import-lerobot`` gives the library back exactly. The dataset is written to a temporary
folder and renamed into place only when it is whole.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.data.lerobot.client import LeRobotBridge, LeRobotError
from dr_core.data.lerobot.layout import DISCRETE_KEY, KEYFRAME_KEY, SIDECAR, SUBTASK_KEY, UNLABELLED
from dr_core.data.records import Demo, Keyframe
from dr_core.data.store import load_library

POSE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz", "gripper_open"]
SIDECAR_FORMAT = 1


@dataclass(frozen=True, kw_only=True)
class ExportReport:
    dataset: Path
    episodes: int
    frames: int
    subtasks: int
    cameras: tuple[str, ...]

    def summary(self) -> str:
        return (
            f"wrote {self.episodes} episodes ({self.frames} frames, {self.subtasks} subtask labels, "
            f"cameras {', '.join(self.cameras) or 'none'}) to {self.dataset}"
        )


def _image(ref: Any) -> np.ndarray:
    if isinstance(ref, Path):
        from PIL import Image

        with Image.open(ref) as im:
            return np.asarray(im.convert("RGB"))
    return np.asarray(ref, dtype=np.uint8)[..., :3]


def _state(kf: Keyframe, joints: int) -> np.ndarray:
    p = kf.gripper_pose
    q = list(kf.joint_positions)[:joints] + [0.0] * (joints - len(kf.joint_positions))
    return np.array([*p.position, *p.quat_wxyz, float(kf.gripper_open), *q], dtype=np.float64)


def _episode_arrays(
    demo: Demo, cameras: tuple[str, ...], joints: int, subtask_ids: dict[str, int]
) -> dict[str, np.ndarray]:
    kfs = demo.keyframes
    state = np.stack([_state(k, joints) for k in kfs])
    # Each frame's action is the segment's a_k as stored, which can differ from the next
    # keyframe's pose in the last digits (the action's quaternion is normalised on its own).
    action = np.array(
        [
            [*k.action.position, *k.action.quat_wxyz, float(k.action.gripper_open)] if k.action else s[:8]
            for k, s in zip(kfs[1:], state[1:], strict=True)
        ]
        + [state[-1, :8].tolist()],
        dtype=np.float64,
    )
    discrete = np.array(
        [list(k.action.discrete) if k.action else [0] * 7 for k in kfs[1:]] + [[0] * 7], dtype=np.int64
    )
    labels = [str(k.label) if k.label else UNLABELLED for k in kfs[1:]]
    labels = labels + labels[-1:]  # the last frame ends the last segment
    arrays: dict[str, np.ndarray] = {
        "observation.state": state,
        "action": action,
        DISCRETE_KEY: discrete,
        SUBTASK_KEY: np.array([[subtask_ids[t]] for t in labels], dtype=np.int64),
        KEYFRAME_KEY: np.array([[k.frame] for k in kfs], dtype=np.int64),
    }
    for cam in cameras:
        missing = [k.frame for k in kfs if cam not in k.images]
        if missing:
            raise LeRobotError(
                f"demo {demo.id!r} has no {cam!r} image at frames {missing}; "
                "a LeRobot episode needs one per frame (give --cameras naming cameras every keyframe has)"
            )
        arrays[f"observation.images.{cam}"] = np.stack([_image(k.images[cam]) for k in kfs])
    return arrays


def export_lerobot(
    library: str | Path,
    out: str | Path,
    *,
    repo_id: str | None = None,
    fps: int = 10,
    cameras: tuple[str, ...] | None = None,
    limit: int | None = None,
    python: str | Path | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> ExportReport:
    """Write the library at ``library`` as a LeRobot dataset at ``out`` (which must not exist);
    ``limit`` keeps the first demos only."""
    out = Path(out).absolute()  # the bridge runs in a folder of its own
    if out.exists():
        raise LeRobotError(f"{out} already exists; give a new folder for the LeRobot dataset")
    lib = load_library(library)
    if limit is not None:
        if limit < 1:
            raise LeRobotError(f"limit must be at least 1 demo, got {limit}")
        lib = replace(lib, demos=lib.demos[:limit])
    if not lib.demos:
        raise LeRobotError(f"the library at {library} has no demos to export")
    meta = lib.metadata
    cams = tuple(cameras) if cameras else tuple(meta.cameras)
    unknown = [c for c in cams if c not in meta.cameras]
    if unknown:
        raise LeRobotError(f"cameras {unknown} are not in the library; it has {list(meta.cameras)}")
    joints = max(len(k.joint_positions) for d in lib.demos for k in d.keyframes)
    first = lib.demos[0].keyframes[0]
    shapes = {c: _image(first.images[c]).shape for c in cams if c in first.images}
    texts: list[str] = []
    for d in lib.demos:
        for k in d.segments:
            t = str(k.label) if k.label else UNLABELLED
            if t not in texts:
                texts.append(t)
    subtask_ids = {t: i for i, t in enumerate(texts)}
    features: dict[str, Any] = {
        "observation.state": {
            "dtype": "float64",
            "shape": [8 + joints],
            "names": POSE_NAMES + [f"joint_{i}" for i in range(joints)],
        },
        "action": {"dtype": "float64", "shape": [8], "names": POSE_NAMES},
        DISCRETE_KEY: {
            "dtype": "int64",
            "shape": [7],
            "names": ["ix", "iy", "iz", "iroll", "ipitch", "iyaw", "gripper"],
        },
        SUBTASK_KEY: {"dtype": "int64", "shape": [1], "names": None},
        KEYFRAME_KEY: {"dtype": "int64", "shape": [1], "names": None},
    }
    for c in cams:
        if c not in shapes:
            raise LeRobotError(
                f"the first demo has no {c!r} image; cameras with images: {sorted(first.images)}"
            )
        features[f"observation.images.{c}"] = {
            "dtype": "video",
            "shape": list(shapes[c]),
            "names": ["height", "width", "channels"],
        }
    tmp = out.parent / f".{out.name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames = 0
    episodes: list[dict[str, Any]] = []
    try:
        with LeRobotBridge(python) as bridge:
            bridge.request(
                "create",
                root=str(tmp),
                repo_id=repo_id or f"local/{out.name}",
                fps=fps,
                features=features,
                robot_type=meta.suite,
            )
            for i, demo in enumerate(lib.demos):
                if progress:
                    progress(i, len(lib.demos), demo.id)
                arrays = _episode_arrays(demo, cams, joints, subtask_ids)
                path = bridge.scratch(f"episode{i}")
                np.savez(path, **arrays)
                frames += bridge.request("add_episode", path=path, task=demo.instruction)["frames"]
                Path(path).unlink()
                episodes.append(
                    {
                        "episode_index": i,
                        "demo_id": demo.id,
                        "task": demo.task,
                        "variation": demo.variation,
                        "instruction": demo.instruction,
                        "scene": [
                            {name: s.to_dict() for name, s in sorted(k.scene.items())} for k in demo.keyframes
                        ],
                        "label_sources": [k.label.source if k.label else None for k in demo.segments],
                    }
                )
            bridge.request("finalize", subtasks=texts)
        sidecar = {
            "format": SIDECAR_FORMAT,
            "library": meta.to_dict(),
            "joints": joints,
            "episodes": episodes,
        }
        (tmp / SIDECAR).write_text(json.dumps(sidecar, indent=1))
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ExportReport(dataset=out, episodes=len(episodes), frames=frames, subtasks=len(texts), cameras=cams)
