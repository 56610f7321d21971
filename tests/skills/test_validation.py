"""Whole-demo validation reports."""

from __future__ import annotations

from dr_core.skills import validate_demo, validate_labels

MOVABLE = {"red_block"}


def test_clean_demo_is_ok(pick_place_demo):
    report = validate_demo(pick_place_demo, MOVABLE)
    assert report.ok and not report.warnings, str(report)


def test_report_collects_every_problem():
    report = validate_labels(
        ["Reach[red_block]", "Fly[red_block]", "Move[red_block, bin]", "Reach[red_block]", None],
        [True, True, False, False, True, True],
        MOVABLE,
        scene_objects={"red_block", "bin"},
    )
    msgs = [str(e) for e in report.errors]
    assert not report.ok
    assert any(m.startswith("segment 2: unknown verb 'Fly'") for m in msgs)
    assert any("segment 4: the gripper opens here, so the label must be Release" in m for m in msgs)
    assert any(m == "segment 5: no label" for m in msgs)


def test_objects_must_be_in_the_scene():
    report = validate_labels(
        ["Reach[green_block]"], [True, True], MOVABLE, scene_objects={"red_block", "bin"}
    )
    assert "not in the scene; scene objects: bin, red_block" in report.errors[0].message


def test_grasp_of_a_fixed_object_is_an_error():
    report = validate_labels(["Grasp[table]"], [True, False], MOVABLE)
    assert "Grasp needs a movable object, 'table' is not; movable objects: red_block" in str(report)


def test_grasp_without_a_transition_is_an_error():
    report = validate_labels(["Grasp[red_block]"], [True, True], MOVABLE)
    assert "Grasp needs the gripper to close in this segment, but it stays open" in str(report)


def test_post_processing_rewrites_are_warnings():
    report = validate_labels(["Place[red_block, bin]"], [True, True], MOVABLE)
    assert report.ok
    assert "Place -> Move" in str(report.warnings[0])
    errors, warnings = report.for_segment(0)
    assert errors == [] and len(warnings) == 1


def test_release_mismatch_warns():
    report = validate_labels(["Grasp[red_block]", "Release[bin]"], [True, False, True], {"red_block", "bin"})
    assert report.ok
    assert "releases 'bin' but 'red_block' was grasped" in str(report)


def test_length_mismatch_is_an_error_not_an_exception():
    report = validate_labels(["Reach[a]"], [True], MOVABLE)
    assert not report.ok and "1 labels need the gripper state at 2 keyframes" in str(report)
    assert report.to_dict()["ok"] is False


def test_a_lowercase_verb_is_reported_with_the_valid_verbs():
    report = validate_labels(
        ["Reach[red_block]", "grasp[red_block]"], [True, True, False], MOVABLE, scene_objects={"red_block"}
    )
    assert not report.ok
    (msg,) = [str(e) for e in report.errors]
    assert msg.startswith("segment 2: unknown verb 'grasp'. Did you mean 'Grasp'?")
    assert "Valid verbs: Reach, Move, Grasp" in msg
