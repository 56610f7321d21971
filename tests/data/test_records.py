"""Records: validation, the o_0..o_K layout, and dict round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dr_core.data.records import Action, Demo, Keyframe, ObjectState, Pose
from dr_core.decompose.skills import SkillLabel
from dr_core.exceptions import ActionError, LibraryError


def test_demo_layout(pick_place_demo):
    d = pick_place_demo
    assert d.num_segments == 4 and len(d.keyframes) == 5
    assert d.keyframes[0].action is None and d.keyframes[0].label is None
    assert [str(s) for s in d.skills] == [
        "Reach[red_block]",
        "Grasp[red_block]",
        "Move[red_block, bin]",
        "Release[red_block]",
    ]
    assert d.gripper_open == (True, True, False, False, True)
    assert d.is_labelled


def test_round_trip(pick_place_demo, tmp_path):
    kf = pick_place_demo.keyframes[0]
    with_image = Demo(
        id="x",
        task="t",
        variation=1,
        instruction="i",
        keyframes=(
            Keyframe(
                frame=0,
                gripper_pose=kf.gripper_pose,
                gripper_open=True,
                images={"front": Path("img/x_0_front.png")},
                scene={"cup": ObjectState(position=(0, 0, 1), quat_wxyz=(1, 0, 0, 0))},
            ),
        ),
    )
    for demo in (pick_place_demo, with_image):
        back = Demo.from_dict(demo.to_dict())
        assert back == demo
    back = Demo.from_dict(with_image.to_dict(), image_root=tmp_path)
    assert back.keyframes[0].images["front"] == tmp_path / "img/x_0_front.png"


def test_in_memory_images_are_not_part_of_equality(pick_place_demo):
    kf = pick_place_demo.keyframes[0]
    a = Keyframe(
        frame=0, gripper_pose=kf.gripper_pose, gripper_open=True, images={"front": np.zeros((2, 2, 3))}
    )
    b = Keyframe(frame=0, gripper_pose=kf.gripper_pose, gripper_open=True)
    assert a == b


def test_with_labels(pick_place_demo):
    new = pick_place_demo.with_labels([SkillLabel.parse("Reach[bin]")] + list(pick_place_demo.skills[1:]))
    assert str(new.skills[0]) == "Reach[bin]" and str(pick_place_demo.skills[0]) == "Reach[red_block]"
    with pytest.raises(LibraryError, match="has 4 segments, got 1 labels"):
        pick_place_demo.with_labels([None])


def test_validation():
    pose = Pose(position=(0, 0, 1))
    with pytest.raises(LibraryError, match="strictly increasing"):
        Demo(
            id="a",
            task="t",
            variation=0,
            instruction="",
            keyframes=(
                Keyframe(frame=3, gripper_pose=pose, gripper_open=True),
                Keyframe(frame=3, gripper_pose=pose, gripper_open=True),
            ),
        )
    with pytest.raises(LibraryError, match="no keyframes"):
        Demo(id="a", task="t", variation=0, instruction="", keyframes=())
    with pytest.raises(ActionError, match="position must have 3 values"):
        Pose(position=(0, 0))
    with pytest.raises(ActionError, match="non-zero finite quaternion"):
        Pose(position=(0, 0, 0), quat_wxyz=(0, 0, 0, 0))
    with pytest.raises(ActionError, match="7 ints"):
        Action(position=(0, 0, 0), quat_wxyz=(1, 0, 0, 0), gripper_open=True, discrete=(1, 2))
    with pytest.raises(LibraryError, match="missing field 'instruction'"):
        Demo.from_dict({"id": "a", "task": "t", "keyframes": []})


def test_quaternions_are_normalised_with_nonnegative_w():
    p = Pose(position=(0, 0, 0), quat_wxyz=(-2, 0, 0, 0))
    assert p.quat_wxyz == (1.0, 0.0, 0.0, 0.0)
