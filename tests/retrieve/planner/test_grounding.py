"""Instruction grounding of planned objects and the Grasp restriction of the plan grammar."""

from __future__ import annotations

import re

import pytest

from dr_core.actions import ActionCodec
from dr_core.decompose.skills import SkillLabel, parse_plan
from dr_core.llm import BaseClient, Completion, ConstraintViolation, SkillPlanConstraint
from dr_core.retrieve.planner import GraspRule, PlanningAgent, SceneState
from dr_core.retrieve.planner.grounding import ground_plan, named_objects

CODEC = ActionCodec.rlbench()  # the paper's RLBench grid: the scenes' positions are voxelised on it


def plan(text: str) -> list[SkillLabel]:
    return list(parse_plan(text))


def text(labels) -> str:
    return ", ".join(str(x) for x in labels)


def test_objects_are_found_by_phrase_by_all_words_or_by_a_unique_last_word():
    objs = ["umbrella", "umbrella_stand"]
    assert named_objects(objs, "put the umbrella in the umbrella stand") == ["umbrella", "umbrella_stand"]
    assert named_objects(["green_rack", "red_rack", "plate"], "take plate off the red colored dish rack") == [
        "plate",
        "red_rack",
    ]
    assert named_objects(["phone", "phone_base"], "put the phone on the base") == ["phone", "phone_base"]
    # "rack" alone is ambiguous between two racks: neither is named by it.
    assert named_objects(["green_rack", "red_rack"], "touch the rack") == []


def test_the_held_object_is_swapped_to_the_one_the_instruction_names():
    g = ground_plan(
        plan(
            "Reach[blue_book], Grasp[blue_book], Lift[blue_book], "
            "Move[blue_book, bookshelf], Release[blue_book]"
        ),
        "put the red book on the bookshelf",
        ["blue_book", "red_book", "bookshelf"],
        ["red_book", "blue_book"],
    )
    assert text(g.labels) == (
        "Reach[red_book], Grasp[red_book], Lift[red_book], Move[red_book, bookshelf], Release[red_book]"
    )
    assert g.changes == ("held: blue_book <-> red_book (named by the instruction)",)


def test_a_reversed_plan_is_swapped_back_whole():
    g = ground_plan(
        plan(
            "Reach[chopping_board], Grasp[chopping_board], Move[chopping_board, knife], "
            "Place[chopping_board, knife], Release[chopping_board]"
        ),
        "put the knife on the chopping board",
        ["chopping_board", "knife"],
        ["knife"],
    )
    assert text(g.labels) == (
        "Reach[knife], Grasp[knife], Move[knife, chopping_board], "
        "Place[knife, chopping_board], Release[knife]"
    )


def test_physical_consistency_reach_what_is_grasped_move_and_release_what_is_held():
    g = ground_plan(
        plan("Reach[phone], Reach[phone_base], Grasp[phone], Move[phone_base, phone], Release[phone_base]"),
        "put the phone on the base",
        ["phone", "phone_base"],
        ["phone"],
    )
    assert text(g.labels) == (
        "Reach[phone], Reach[phone], Grasp[phone], Move[phone, phone_base], Release[phone]"
    )
    assert len(g.changes) == 3


def test_the_destination_follows_the_instruction():
    g = ground_plan(
        plan("Reach[plate], Grasp[plate], Move[plate, green_rack], Place[plate, green_rack], Release[plate]"),
        "take plate off the red colored dish rack",
        ["plate", "green_rack", "red_rack"],
        ["plate"],
    )
    assert "Place[plate, red_rack]" in text(g.labels) and "green_rack" not in text(g.labels)


def test_nothing_changes_when_the_instruction_names_nothing_it_can_bind():
    labels = plan("Reach[drawer_handle], Grasp[drawer_handle], Open[drawer], Release[drawer_handle]")
    g = ground_plan(labels, "open it", ["drawer", "drawer_handle"], ["drawer_handle"])
    assert list(g.labels) == labels and g.changes == ()
    # Opening a drawer while holding its handle is not a "move the held object" skill.
    g = ground_plan(labels, "open the drawer", ["drawer", "drawer_handle"], ["drawer_handle"])
    assert list(g.labels) == labels


def test_the_grammar_takes_grasp_only_on_graspable_objects():
    c = SkillPlanConstraint(objects=["fridge", "fridge_door"], graspable=())
    with pytest.raises(ConstraintViolation, match="'fridge_door' cannot be grasped; graspable: none"):
        c.validate("Reach[fridge_door], Grasp[fridge_door]")
    assert [str(x) for x in c.validate("Reach[fridge_door], Close[fridge_door]")] == [
        "Reach[fridge_door]",
        "Close[fridge_door]",
    ]
    # The decoding grammar itself (not only the validator) leaves Grasp out.
    assert re.fullmatch(c.regex, "Reach[fridge_door], Close[fridge_door]")
    assert re.fullmatch(c.regex, "Reach[fridge_door], Grasp[fridge_door]") is None
    c = SkillPlanConstraint(objects=["bin", "red_block"], graspable=["red_block"])
    c.validate("Grasp[red_block]")
    with pytest.raises(ConstraintViolation, match="graspable: red_block"):
        c.validate("Grasp[bin]")
    # None: any scene object may be grasped (a task the registry does not know).
    SkillPlanConstraint(objects=["bin", "red_block"]).validate("Grasp[bin]")


class Scripted(BaseClient):
    name = model = "scripted"

    def __init__(self, replies):
        super().__init__()
        self.replies = list(replies)

    def _generate(self, messages, settings, constraint):
        return Completion(text=self.replies.pop(0), model=self.model, backend=self.name)


def test_the_agent_grounds_its_plan_and_records_what_it_changed():
    scene = SceneState(
        objects={"red_block": (0.2, 0.0, 0.8), "green_block": (0.3, 0.1, 0.8), "plate": (0.4, 0.1, 0.76)},
        gripper_open=True,
        movable_objects=("green_block", "red_block"),
    )
    reply = "Reach[green_block], Grasp[green_block], Move[green_block, plate], Release[green_block]"
    rule = GraspRule(("green_block", "plate", "red_block"), ("green_block", "red_block"))
    agent = PlanningAgent(Scripted([reply]), grasp_rule=rule, codec=CODEC)
    p = agent.plan("put the red block on the plate", scene)
    assert p.text == "Reach[red_block], Grasp[red_block], Move[red_block, plate], Release[red_block]"
    assert p.grounding and p.summary()["grounding"] == list(p.grounding)
    raw = PlanningAgent(Scripted([reply]), ground=False, codec=CODEC).plan(
        "put the red block on the plate", scene
    )
    assert raw.text == reply and raw.grounding == ()
    # The grammar the client receives forbids grasping what the registry says cannot move,
    # but only in the registry's own scene (the same task name on RLBench has other objects).
    assert agent.constraint(scene).graspable == ("green_block", "red_block")
    other = SceneState(objects={"cup": (0.2, 0.0, 0.8), "plate": (0.4, 0.1, 0.76)}, gripper_open=True)
    assert agent.constraint(other).graspable is None
