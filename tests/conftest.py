"""Shared fixtures: small synthetic demos built in code (no files, no network)."""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from dr_core.actions import ActionCodec
from dr_core.data.records import Demo, Keyframe, ObjectState, Pose
from dr_core.decompose.skills import SkillLabel


def build_demo(
    skills: Sequence[str | None],
    gripper_open: Sequence[bool] | None = None,
    *,
    demo_id: str = "demo-0",
    task: str = "put_block_in_bin",
    instruction: str = "put the red block in the bin",
    scene: dict[str, tuple[float, float, float]] | None = None,
    codec: ActionCodec | None = None,
) -> Demo:
    """A demo with one keyframe per skill plus o_0; poses walk along x so actions differ."""
    codec = codec or ActionCodec.rlbench()
    k = len(skills)
    g = list(gripper_open) if gripper_open is not None else [True] * (k + 1)
    assert len(g) == k + 1
    scene = scene or {"red_block": (0.1, 0.0, 0.8), "bin": (0.3, 0.2, 0.8)}
    states = {n: ObjectState(position=p) for n, p in scene.items()}
    kfs = []
    for i in range(k + 1):
        pos = (0.0 + 0.05 * i, 0.0, 1.0)
        quat = (0.0, 1.0, 0.0, 0.0)
        kfs.append(
            Keyframe(
                frame=10 * i,
                gripper_pose=Pose(position=pos, quat_wxyz=quat),
                gripper_open=g[i],
                joint_positions=(0.0,) * 7,
                scene=states if i == 0 else {},
                action=None if i == 0 else codec.encode_action(pos, quat, g[i]),
                label=None if i == 0 or skills[i - 1] is None else SkillLabel.parse(skills[i - 1]),
            )
        )
    return Demo(id=demo_id, task=task, variation=0, instruction=instruction, keyframes=tuple(kfs))


@pytest.fixture
def make_demo():
    return build_demo


@pytest.fixture
def pick_place_demo():
    return build_demo(
        ["Reach[red_block]", "Grasp[red_block]", "Move[red_block, bin]", "Release[red_block]"],
        [True, True, False, False, True],
    )


def pytest_collection_modifyitems(config, items):
    """Files with the most slow tests first, each file kept whole and in its own order.

    pytest-xdist (``--dist loadfile``) hands whole files to workers in this order: starting the
    long ones (the README's commands, the browser tests) first keeps one worker from being left
    with a long file after the other has finished.
    """
    slow: dict[str, int] = {}
    for item in items:
        slow.setdefault(item.nodeid.split("::")[0], 0)
        if item.get_closest_marker("slow") is not None:
            slow[item.nodeid.split("::")[0]] += 1
    first_seen = {f: i for i, f in enumerate(slow)}
    items.sort(key=lambda it: (-slow[it.nodeid.split("::")[0]], first_seen[it.nodeid.split("::")[0]]))
