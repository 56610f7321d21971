"""The observation as the LLM reads it: object name -> voxel indices, plus the gripper state.

As in X-ICM, objects are given by position only (voxelised with the action codec's grid, so
the numbers are in the same space as the actions), sorted by name for a deterministic prompt.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from dr_core.actions import ActionCodec
from dr_core.data.records import Keyframe, ObjectState, Pose


def _voxel(codec: ActionCodec, position: Sequence[float]) -> list[int]:
    return [int(v) for v in codec.voxelize(np.asarray(position, dtype=float)[None])[0]]


def scene_voxels(
    scene: Mapping[str, ObjectState | Sequence[float]], codec: ActionCodec
) -> dict[str, list[int]]:
    """Object name -> [ix, iy, iz], sorted by name."""
    out = {}
    for name in sorted(scene):
        s = scene[name]
        out[name] = _voxel(codec, s.position if isinstance(s, ObjectState) else s)
    return out


def observation_text(
    scene: Mapping[str, ObjectState | Sequence[float]],
    codec: ActionCodec,
    gripper_open: bool,
    gripper_pose: Pose | None = None,
) -> str:
    """``{"bin": [60, 40, 2], "red_block": [45, 50, 2]}, gripper: open at [50, 50, 40, 36, 36, 36, 1]``."""
    objs = ", ".join(
        f'"{name}": [{", ".join(map(str, v))}]' for name, v in scene_voxels(scene, codec).items()
    )
    state = "open" if gripper_open else "closed"
    if gripper_pose is None:
        return f"{{{objs}}}, gripper: {state}"
    pose = codec.encode(gripper_pose.position, gripper_pose.quat_wxyz, gripper_open)
    return f"{{{objs}}}, gripper: {state} at [{', '.join(map(str, pose))}]"


def keyframe_observation_text(keyframe: Keyframe, codec: ActionCodec) -> str:
    return observation_text(keyframe.scene, codec, keyframe.gripper_open, keyframe.gripper_pose)


def xicm_observation(instruction: str, voxels: Mapping[str, Sequence[int]]) -> str:
    """X-ICM's observation string, exactly as its ``form_obs(..., cross_task_eval=1)`` writes
    it: ``['instruction': put the cup in the bin, {'cup': [52, 40, 3], 'bin': [60, 30, 1]}]``
    (Python's repr of a name -> voxel dict; position only, no gripper)."""
    objs = ", ".join(f"{name!r}: [{', '.join(str(int(v)) for v in vox)}]" for name, vox in voxels.items())
    return f"['instruction': {instruction}, {{{objs}}}]"
