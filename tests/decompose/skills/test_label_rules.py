"""Gripper constraints and rule post-processing, on worked examples."""

from __future__ import annotations

import pytest

from dr_core.decompose.skills import SkillLabel, clean_labels, constrain_and_clean
from dr_core.exceptions import SkillLabelError

MOVABLE = {"red_block", "cup", "lid"}


def texts(labels):
    return [str(x) for x in labels]


def test_gripper_transitions_force_grasp_and_release():
    # o_0..o_4: open, open, closed, closed, open
    out = constrain_and_clean(
        ["Reach[red_block]", "Reach[red_block]", "Move[red_block, bin]", "Move[red_block, bin]"],
        [True, True, False, False, True],
        MOVABLE,
    )
    assert texts(out) == [
        "Reach[red_block]",
        "Grasp[red_block]",
        "Move[red_block, bin]",
        "Release[red_block]",
    ]


def test_release_names_the_object_that_was_grasped():
    out = constrain_and_clean(
        ["Grasp[cup]", "Place[cup, plate]", "Release[plate]"], [True, False, False, True], MOVABLE
    )
    assert texts(out) == ["Grasp[cup]", "Place[cup, plate]", "Release[cup]"]


def test_grasp_picks_the_movable_object_of_the_label():
    out = constrain_and_clean(["Place[plate, cup]"], [True, False], MOVABLE)
    assert texts(out) == ["Grasp[cup]"]


def test_relational_argument_order_is_movable_then_target():
    out = constrain_and_clean(["Grasp[cup]", "Place[plate, cup]"], [True, False, False], MOVABLE)
    assert texts(out) == ["Grasp[cup]", "Place[cup, plate]"]
    # Both movable, or neither: the order given is kept.
    out = constrain_and_clean(["Grasp[cup]", "Stack[cup, red_block]"], [True, False, False], MOVABLE)
    assert texts(out)[1] == "Stack[cup, red_block]"


def test_carrying_verb_with_open_gripper_becomes_move():
    out = constrain_and_clean(["Place[red_block, bin]", "Close[lid, box]"], [True, True, True], MOVABLE)
    assert texts(out) == ["Move[red_block, bin]", "Move[lid, box]"]
    # Pushing with an open gripper is a real skill and stays.
    assert texts(constrain_and_clean(["Push[red_block, target]"], [True, True], MOVABLE)) == [
        "Push[red_block, target]"
    ]
    # Closing a drawer (one object) needs no grasp.
    assert texts(constrain_and_clean(["Close[drawer]"], [True, True], MOVABLE)) == ["Close[drawer]"]


def test_grasp_without_a_gripper_change_is_downgraded():
    assert texts(constrain_and_clean(["Grasp[cup]"], [True, True], MOVABLE)) == ["Move[cup]"]


def test_changes_are_reported_and_provenance_kept():
    lab = SkillLabel.parse("Reach[cup]", source="vlm", labeled_at=5.0)
    res = clean_labels([lab], [True, False], MOVABLE)
    assert texts(res.labels) == ["Grasp[cup]"]
    assert res.labels[0].source == "vlm" and res.labels[0].labeled_at == 5.0
    (c,) = res.changes
    assert (c.segment, c.before, c.after) == (0, "Reach[cup]", "Grasp[cup]")
    assert "Grasp" in c.rule
    assert clean_labels(["Reach[cup]"], [True, True], MOVABLE).changes == ()


def test_length_mismatch_is_explained():
    with pytest.raises(SkillLabelError, match=r"2 labels need the gripper state at 3 keyframes"):
        constrain_and_clean(["Reach[a]", "Grasp[a]"], [True, False], MOVABLE)


def test_held_after_and_held_argument_follow_the_vocabulary():
    from dr_core.decompose.skills.label_rules import held_after, held_argument

    parse = SkillLabel.parse
    assert held_after(parse("Grasp[red_block]"), None) == "red_block"
    assert held_after(parse("Lift[red_block]"), "red_block") == "red_block"
    assert held_after(parse("Release[red_block]"), "red_block") is None
    # The skills that move the held object: Lift, and a carrying verb's two-object form.
    assert held_argument(parse("Lift[green_block]")) == "green_block"
    assert held_argument(parse("Place[cup, plate]")) == "cup"
    assert held_argument(parse("Close[lid, jar]")) == "lid"
    assert held_argument(parse("Close[drawer]")) is None  # an articulated part, not held
    assert held_argument(parse("Reach[red_block]")) is None
    assert held_argument(parse("Move[red_block, bin]")) is None
