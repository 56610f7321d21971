"""The skill-augmented prompt and the X-ICM baseline."""

from __future__ import annotations

import pytest

from dr_core.actions import ActionCodec
from dr_core.data.records import ObjectState, Pose
from dr_core.recompose.prompting import (
    PromptError,
    PromptExample,
    PromptQuery,
    build_prompt,
    observation_text,
)

CODEC = ActionCodec.rlbench()


def test_observation_text_is_voxels_sorted_by_name():
    scene = {
        "red_block": ObjectState(position=(0.2, 0.0, 0.8)),
        "bin": ObjectState(position=(-0.3, 0.49, 0.6)),
    }
    assert (
        observation_text(scene, CODEC, True)
        == '{"bin": [0, 99, 0], "red_block": [50, 50, 20]}, gripper: open'
    )
    pose = Pose(position=(0.2, 0.0, 1.0), quat_wxyz=(1, 0, 0, 0))
    assert observation_text(scene, CODEC, False, pose).endswith(
        "gripper: closed at [50, 50, 40, 36, 36, 36, 0]"
    )


def test_skill_augmented_prompt_layout(pick_place_demo):
    ex = PromptExample.from_demo(pick_place_demo, CODEC)
    q = PromptQuery(
        instruction="put the red block on the plate",
        observation='{"plate": [1, 2, 3]}, gripper: open',
        plan=("Reach[red_block]", "Grasp[red_block]"),
    )
    p = build_prompt([ex, ex], q, CODEC)
    assert [s.name for s in p.sections] == ["system", "demo 1", "demo 2", "query"]
    demo = p.sections[1].text
    assert demo.startswith("Demonstration 1\ninstruction: put the red block in the bin\nobservation: {")
    assert "plan: Reach[red_block], Grasp[red_block], Move[red_block, bin], Release[red_block]" in demo
    # (skill, action) pairs, one per segment, the action being the keyframe's 7 ints
    pairs = demo.split("skill-action pairs:\n")[1].splitlines()
    assert len(pairs) == 4
    assert (
        pairs[1]
        == f"(Grasp[red_block], [{', '.join(map(str, pick_place_demo.keyframes[2].action.discrete))}])"
    )
    assert p.sections[-1].text.endswith("plan: Reach[red_block], Grasp[red_block]\nactions:")
    assert "output" not in p.system.lower() or "actions for the new task only" in p.system
    assert "0-99" in p.system and "0-71" in p.system
    assert p.messages()[0]["role"] == "system" and p.messages()[1]["content"] == p.user
    assert p.user.startswith(p.demo_block)  # the demo block is a stable prefix across steps


def test_xicm_style_is_x_icms_exact_strings(pick_place_demo):
    ex = PromptExample.from_demo(pick_place_demo, CODEC, require_skills=False)
    q = PromptQuery(
        instruction="put the cup in the bin",
        observation="(unused by X-ICM)",
        plan=("Reach[a]",),
        objects={"bin": [60, 30, 1], "cup": [52, 40, 3]},
    )
    p = build_prompt([ex, ex], q, CODEC, style="xicm")
    # X-ICM's crosstask_icl_agent.py system prompt, verbatim
    assert p.system.startswith("You are a Franka Panda robot with a parallel gripper. We provide you")
    assert p.system.endswith("that match the trends in the demos. Do not output anything else.")
    demo = p.sections[1].text
    scene = ", ".join(
        f"'{n}': [{', '.join(map(str, CODEC.voxelize([s.position])[0]))}]"
        for n, s in sorted(pick_place_demo.keyframes[0].scene.items())
    )
    acts = ", ".join("[" + ", ".join(map(str, kf.action.discrete)) + "]" for kf in pick_place_demo.segments)
    assert demo == f"['instruction': put the red block in the bin, {{{scene}}}]>[{acts}], "
    query = "['instruction': put the cup in the bin, {'bin': [60, 30, 1], 'cup': [52, 40, 3]}]>"
    assert p.sections[-1].text == query
    # one run-on user string: demo, demo, query (no headers, no gripper, no plan, no ranges)
    assert p.user == demo + demo + query
    assert "Grasp[" not in p.user and "gripper" not in p.user and "Demonstration" not in p.user
    assert p.num_demos == 2 and p.to_dict()["num_demos"] == 2


def test_xicm_style_needs_object_voxels(pick_place_demo):
    ex = PromptExample.from_demo(pick_place_demo, CODEC, require_skills=False)
    with pytest.raises(PromptError, match="object voxels"):
        build_prompt([ex], PromptQuery(instruction="x", observation="{}"), CODEC, style="xicm")


def test_demo_actions_follow_the_codecs_rotation_rounding(pick_place_demo):
    floor = PromptExample.from_demo(pick_place_demo, CODEC)
    rnd = PromptExample.from_demo(pick_place_demo, CODEC.with_rounding("round"))
    assert floor.actions == tuple(kf.action.discrete for kf in pick_place_demo.segments)
    assert rnd.actions == tuple(
        CODEC.with_rounding("round").encode(kf.action.position, kf.action.quat_wxyz, kf.action.gripper_open)
        for kf in pick_place_demo.segments
    )


def test_deterministic_and_token_counts(pick_place_demo):
    ex = PromptExample.from_demo(pick_place_demo, CODEC)
    q = PromptQuery(instruction="x", observation="{}, gripper: open", plan=())
    a, b = build_prompt([ex], q, CODEC), build_prompt([ex], q, CODEC)
    assert a.text == b.text
    counts = a.token_counts(lambda s: s.split())
    assert set(counts) == {"system", "demo 1", "query", "total"}
    assert counts["total"] == sum(v for k, v in counts.items() if k != "total")

    class Tok:  # the transformers tokenizer shape
        def encode(self, text, add_special_tokens=True):
            return list(text)

    assert a.token_counts(Tok())["query"] == len(a.sections[-1].text)


def test_errors(make_demo):
    unlabelled = make_demo([None, "Grasp[red_block]"], [True, True, False])
    with pytest.raises(PromptError, match=r"segments \[1\] have no skill label"):
        PromptExample.from_demo(unlabelled, CODEC)
    PromptExample.from_demo(unlabelled, CODEC, require_skills=False)  # fine for the baseline
    with pytest.raises(PromptError, match="valid: skill_augmented, xicm"):
        build_prompt([], PromptQuery(instruction="", observation=""), CODEC, style="fancy")
