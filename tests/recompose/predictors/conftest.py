"""A small pick-and-place library whose actions are placed relative to the objects."""

from __future__ import annotations

import pytest

from dr_core.actions import ActionCodec
from dr_core.data.records import Demo, Keyframe, ObjectState, Pose

DOWN = (0.0, 1.0, 0.0, 0.0)  # gripper pointing down
CODEC = ActionCodec.rlbench()


def pick_place(demo_id: str, block, bin_, task="put_block_in_bin") -> Demo:
    bx, by, bz = block
    nx, ny, nz = bin_
    poses = [
        ((0.0, 0.0, 1.1), True, None),
        ((bx, by, bz + 0.1), True, "Reach[red_block]"),
        ((bx, by, bz), False, "Grasp[red_block]"),
        ((nx, ny, nz + 0.15), False, "Move[red_block, bin]"),
        ((nx, ny, nz + 0.15), True, "Release[red_block]"),
    ]
    from dr_core.decompose.skills import SkillLabel

    scene = {"red_block": ObjectState(position=block), "bin": ObjectState(position=bin_)}
    kfs = []
    for i, (p, g, label) in enumerate(poses):
        kfs.append(
            Keyframe(
                frame=10 * i,
                gripper_pose=Pose(position=p, quat_wxyz=DOWN),
                gripper_open=g,
                scene=scene if i <= 1 else {},
                action=None if i == 0 else CODEC.encode_action(p, DOWN, g),
                label=None if label is None else SkillLabel.parse(label),
            )
        )
    return Demo(
        id=demo_id, task=task, variation=0, instruction="put the red block in the bin", keyframes=tuple(kfs)
    )


def press(demo_id: str, button) -> Demo:
    from dr_core.decompose.skills import SkillLabel

    x, y, z = button
    scene = {"button": ObjectState(position=button)}
    poses = [((0.0, 0.0, 1.1), None), ((x, y, z + 0.1), "Reach[button]"), ((x, y, z + 0.01), "Press[button]")]
    kfs = [
        Keyframe(
            frame=10 * i,
            gripper_pose=Pose(position=p, quat_wxyz=DOWN),
            gripper_open=True,
            scene=scene if i == 0 else {},
            action=None if i == 0 else CODEC.encode_action(p, DOWN, True),
            label=None if lab is None else SkillLabel.parse(lab),
        )
        for i, (p, lab) in enumerate(poses)
    ]
    return Demo(
        id=demo_id, task="push_button", variation=0, instruction="press the button", keyframes=tuple(kfs)
    )


@pytest.fixture
def library():
    from dr_core.recompose.predictors import SkillLibrary

    demos = [pick_place(f"pick-{i}", (0.1 + 0.02 * i, 0.0, 0.8), (0.3, 0.2, 0.8)) for i in range(3)]
    demos += [press(f"press-{i}", (0.0, -0.2 + 0.05 * i, 0.8)) for i in range(2)]
    return SkillLibrary(demos=demos, codec=CODEC)


@pytest.fixture
def query_obs():
    from dr_core.envs.base import Observation

    return Observation(
        gripper_pose=Pose(position=(0.0, 0.0, 1.1), quat_wxyz=DOWN),
        gripper_open=True,
        joint_positions=(0.0,) * 7,
        joint_velocities=(0.0,) * 7,
        objects={
            "red_block": ObjectState(position=(0.2, -0.1, 0.8)),
            "plate": ObjectState(position=(0.0, 0.3, 0.8)),
        },
    )
