"""Whole-demo validation reports."""

from __future__ import annotations

from dr_core.decompose.skills import validate_demo, validate_labels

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
    assert "Release[bin] releases bin but the gripper holds red_block (grasped at segment 1)" in str(report)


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


# -- held-object consistency -------------------------------------------------------------------
BLOCKS = {"red_block", "green_block", "lid"}


def held_warnings(labels, gripper):
    report = validate_labels(labels, gripper, BLOCKS, vocabulary=None)
    return report, [str(w) for w in report.warnings]


def test_a_skill_on_another_object_than_the_held_one_warns_naming_both():
    report, warnings = held_warnings(
        ["Reach[red_block]", "Grasp[red_block]", "Lift[green_block]"], [True, True, False, False]
    )
    assert report.ok  # a warning for the reviewer, not an error
    assert warnings == [
        "segment 3: Lift[green_block] acts on green_block but the gripper holds red_block "
        "(grasped at segment 2)"
    ]
    assert report.for_segment(2)[1] == [warnings[0].removeprefix("segment 3: ")]


def test_consistent_labels_have_no_held_object_warning():
    _, warnings = held_warnings(
        ["Grasp[red_block]", "Lift[red_block]", "Place[red_block, green_block]", "Release[red_block]"],
        [True, False, False, False, True],
    )
    assert warnings == []


def test_a_carrying_skill_must_move_the_held_object():
    _, warnings = held_warnings(
        ["Grasp[red_block]", "Stack[green_block, lid]", "Release[red_block]"], [True, False, False, True]
    )
    assert warnings == [
        "segment 2: Stack[green_block, lid] acts on green_block but the gripper holds red_block "
        "(grasped at segment 1)"
    ]


def test_lift_with_nothing_grasped_warns():
    _, warnings = held_warnings(["Reach[red_block]", "Lift[red_block]"], [True, True, True])
    assert warnings == [
        "segment 2: Lift[red_block] acts on red_block but the gripper holds nothing "
        "(nothing is grasped before it)"
    ]
    _, warnings = held_warnings(
        ["Grasp[red_block]", "Release[red_block]", "Lift[red_block]"], [True, False, True, True]
    )
    assert warnings == [
        "segment 3: Lift[red_block] acts on red_block but the gripper holds nothing (released at segment 2)"
    ]


def test_articulated_parts_and_rewrites_are_not_held_object_warnings():
    # Close[lid] closes an articulated part (no held object); Close[lid, box] carries the lid.
    _, warnings = held_warnings(["Reach[lid]", "Close[lid]"], [True, True, True])
    assert warnings == []
    _, warnings = held_warnings(
        ["Grasp[red_block]", "Close[lid, green_block]", "Release[red_block]"], [True, False, False, True]
    )
    assert warnings == [
        "segment 2: Close[lid, green_block] acts on lid but the gripper holds red_block "
        "(grasped at segment 1)"
    ]
    # Reversed arguments are swapped by the post-processing; that warning is the only one.
    report = validate_labels(
        ["Grasp[red_block]", "Place[table, red_block]", "Release[red_block]"],
        [True, False, False, True],
        {"red_block"},
    )
    assert [str(w) for w in report.warnings] == [
        "segment 2: relational order (movable, target): Place[table, red_block] -> Place[red_block, table]"
    ]


def test_what_is_held_is_unknown_after_a_label_that_does_not_parse():
    report, warnings = held_warnings(["Fly[red_block]", "Lift[green_block]"], [True, False, False])
    assert not report.ok and warnings == []
