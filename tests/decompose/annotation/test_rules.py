"""The rule annotator: labels from the gripper, the motion and the instruction alone."""

from __future__ import annotations

from dataclasses import replace

from dr_core.data.records import Pose
from dr_core.data.store import load_library, shipped_library_path
from dr_core.decompose.annotation.rules import RuleAnnotator, noun_phrases
from dr_core.workbench.labels import is_proposal, label_status


def test_noun_phrases_are_the_instructions_objects_in_order():
    assert noun_phrases("put the red block on the plate") == ["red_block", "plate"]
    assert noun_phrases("stack the red cup on the blue cup") == ["red_cup", "blue_cup"]
    assert noun_phrases("pick up the red block and lift it") == ["red_block"]
    assert noun_phrases("close the drawer") == ["drawer"]
    assert noun_phrases("Push the Green button!") == ["green_button"]
    assert noun_phrases("lift it") == []


def _hidden(demo):
    return replace(demo, keyframes=tuple(replace(k, scene={}, label=None) for k in demo.keyframes))


def test_a_pick_and_place_demo_is_labelled_as_the_ground_truth_from_its_motion_alone():
    lib = load_library(shipped_library_path())
    for task in ("put_block_in_bin", "stack_blocks", "pick_and_lift"):
        demo = lib.by_task(task)[0]
        got = RuleAnnotator().annotate(_hidden(demo)).demo
        assert got.skills == demo.skills, task
        assert all(s.source == "rules" for s in got.skills)


def test_known_object_names_turn_phrases_into_the_tasks_objects():
    lib = load_library(shipped_library_path())
    demo = lib.by_task("open_drawer")[0]
    meta = lib.metadata.tasks["open_drawer"]
    plain = RuleAnnotator().annotate(_hidden(demo)).demo
    named = RuleAnnotator(objects=meta.objects, movable=meta.movable_objects).annotate(_hidden(demo)).demo
    assert "Grasp[drawer]" in [str(s) for s in plain.skills]  # the instruction names no handle
    assert named.skills == demo.skills  # Grasp[drawer_handle], Open[drawer]


def test_a_lift_needs_the_rise_to_outweigh_the_sideways_travel():
    lib = load_library(shipped_library_path())
    demo = _hidden(lib.by_task("pick_and_lift")[0])
    last = demo.keyframes[-1]
    p = last.gripper_pose.position
    flat = replace(
        last,
        gripper_pose=Pose(position=(p[0] + 0.3, p[1], demo.keyframes[-2].gripper_pose.position[2] + 0.03)),
    )
    moved = replace(demo, keyframes=(*demo.keyframes[:-1], flat))
    assert RuleAnnotator().propose(moved)[-1].verb == "Move"


def test_rule_and_vlm_labels_are_proposals_until_reviewed():
    lib = load_library(shipped_library_path())
    demo = RuleAnnotator().annotate(_hidden(lib.by_task("put_block_in_bin")[0])).demo
    assert is_proposal("rules") and is_proposal("vlm:qwen") and not is_proposal("ground_truth")
    assert label_status(demo) == "proposed"
    assert label_status(demo, reviewed=True) == "reviewed"
    assert label_status(lib.by_task("put_block_in_bin")[0]) == "auto"  # the ground truth's
