"""The relative prompt style: object-relative offsets, their decoding, the reply grammar and parser."""

from __future__ import annotations

import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dr_core.actions import ActionCodec
from dr_core.llm.constraints import SkillActionConstraint
from dr_core.llm.exceptions import ConstraintViolation, LLMConfigError
from dr_core.recompose.prompting import PromptExample, PromptQuery, build_prompt
from dr_core.recompose.prompting.relative import (
    PREVIOUS,
    absolute_actions,
    demo_steps,
    parse_relative,
    reply_lines,
)

CODEC = ActionCodec.rlbench()
PLAN = ("Reach[red_block]", "Grasp[red_block]", "Move[red_block, bin]", "Release[red_block]")


def test_offsets_are_from_the_anchor_or_the_previous_action(pick_place_demo):
    steps = demo_steps(pick_place_demo, CODEC)
    assert [s.skill for s in steps] == list(PLAN)
    # Reach and Grasp: relative to the block; Move: to the bin (the target);
    # Release of the held block: relative to the previous action.
    assert [s.reference for s in steps] == ["red_block", "red_block", "bin", PREVIOUS]
    block = CODEC.voxelize([[0.1, 0.0, 0.8]])[0]
    first = pick_place_demo.keyframes[1].action.discrete
    assert steps[0].action[:3] == tuple(int(v) for v in (first[:3] - block))
    assert steps[0].action[3:] == tuple(first[3:])


def test_decoding_in_the_demos_own_scene_gives_its_actions_back(pick_place_demo):
    steps = demo_steps(pick_place_demo, CODEC)
    scene = {n: s.position for n, s in pick_place_demo.keyframes[0].scene.items()}
    actions, notes = absolute_actions(
        PLAN, [s.action for s in steps], scene, pick_place_demo.keyframes[0].gripper_pose.position, CODEC
    )
    assert actions == tuple(kf.action.discrete for kf in pick_place_demo.segments)
    assert notes == ()


def test_decoding_follows_the_objects_to_a_new_scene(pick_place_demo):
    steps = demo_steps(pick_place_demo, CODEC)
    moved = {"red_block": (0.2, 0.1, 0.8), "bin": (0.5, -0.2, 0.8)}
    actions, _ = absolute_actions(PLAN, [s.action for s in steps], moved, (0.0, 0.0, 1.0), CODEC)
    old = tuple(kf.action.discrete for kf in pick_place_demo.segments)
    # 10 voxels of 1 cm along x and y for the block-relative steps, the bin's shift for Move,
    # and Release moves with the previous (Move) action.
    assert actions[0][:2] == (old[0][0] + 10, old[0][1] + 10)
    assert actions[2][:2] == (old[2][0] + 20, old[2][1] - 40)
    assert actions[3][0] - actions[2][0] == old[3][0] - old[2][0]


def test_a_missing_anchor_falls_back_with_a_note():
    actions, notes = absolute_actions(["Reach[cup]"], [[0, 0, 5, 0, 36, 18, 1]], {}, (0.5, 0.0, 0.5), CODEC)
    assert "'cup' is not in the scene" in notes[0]
    assert actions[0][2] == CODEC.voxelize([[0.5, 0.0, 0.5]])[0][2] + 5


def test_targets_are_clipped_into_the_workspace():
    actions, notes = absolute_actions(
        ["Reach[cup]"], [[0, 0, 99, 0, 36, 18, 1]], {"cup": (0.5, 0, 1.2)}, (0.5, 0, 1.2), CODEC
    )
    assert actions[0][2] == 99 and "clipped" in notes[0]


def test_relative_prompt_is_compact_and_lists_the_plan(pick_place_demo):
    ex = PromptExample.from_demo(pick_place_demo, CODEC)
    q = PromptQuery(instruction="put the red block in the bin", observation="", plan=PLAN)
    prompt = build_prompt([ex], q, CODEC, style="relative")
    demo = prompt.sections[1].text
    assert demo.splitlines()[0] == "Demonstration 1: put the red block in the bin"
    assert demo.splitlines()[1].startswith("Reach[red_block]: [")
    assert "observation" not in demo and "plan:" not in demo
    assert prompt.sections[-1].text.endswith("plan: " + ", ".join(PLAN))
    assert prompt.plan == PLAN
    full = build_prompt([ex], q, CODEC, style="skill_augmented")
    assert len(prompt.user) < len(full.user) / 1.5


def test_relative_prompt_needs_a_plan(pick_place_demo):
    ex = PromptExample.from_demo(pick_place_demo, CODEC)
    with pytest.raises(ValueError, match="needs the query's plan"):
        build_prompt([ex], PromptQuery(instruction="x", observation=""), CODEC, style="relative")


def test_grammar_spells_the_skills_and_allows_signed_offsets():
    c = SkillActionConstraint(PLAN[:2], upper=CODEC.upper)
    reply = "Reach[red_block]: [0, -3, 12, 0, 36, 18, 1]\nGrasp[red_block]: [0, 0, 1, 0, 36, 18, 0]"
    assert c.complies(reply)
    assert c.validate(reply) == ((0, -3, 12, 0, 36, 18, 1), (0, 0, 1, 0, 36, 18, 0))
    assert not c.complies("Grasp[red_block]: [0, 0, 1, 0, 36, 18, 0]")  # the skills come in plan order
    assert not c.complies(
        "Reach[red_block]: [0, 0, 1, -1, 36, 18, 1]\nGrasp[red_block]: [0, 0, 1, 0, 36, 18, 0]"
    )
    assert c.validate("[[0, -3, 12, 0, 36, 18, 1], [0, 0, 1, 0, 36, 18, 0]]")[0] == (0, -3, 12, 0, 36, 18, 1)
    with pytest.raises(ConstraintViolation, match="line 1 must start with 'Reach"):
        c.validate("Lift[red_block]: [0, 0, 1, 0, 36, 18, 1]\nGrasp[red_block]: [0, 0, 1, 0, 36, 18, 0]")
    with pytest.raises(ConstraintViolation, match="dz=150 is out of range -99..99"):
        c.validate("Reach[red_block]: [0, 0, 150, 0, 36, 18, 1]\nGrasp[red_block]: [0, 0, 1, 0, 36, 18, 0]")
    with pytest.raises(LLMConfigError, match="at least one plan skill"):
        SkillActionConstraint([], upper=CODEC.upper)


def test_parser_reports_each_bad_line():
    reply = (
        "Reach[red_block]: [0, -3, 12, 0, 36, 18, 1]\n"
        "Lift[red_block]: [0, 0, 1, 0, 36, 18]\n"
        "Grasp[red_block]: [0, 0, 1, 0, 99, 18, 0]"
    )
    r = parse_relative(reply, PLAN[:3], CODEC)
    assert r.actions == ((0, -3, 12, 0, 36, 18, 1),)
    kinds = [i.kind for i in r.issues]
    assert "wrong_arity" in kinds and "out_of_range" in kinds and "skill_label" in kinds
    assert "plan_mismatch" in kinds
    assert "ipitch=99 (valid 0..71)" in next(i.message for i in r.issues if i.kind == "out_of_range")
    assert [i.kind for i in parse_relative("no actions here", PLAN, CODEC).issues] == ["no_list"]


GOOD = "Reach[red_block]: [0, -3, 12, 0, 36, 18, 1]"
ACTION = (0, -3, 12, 0, 36, 18, 1)
SPACES = " " * 4000


@pytest.mark.parametrize(
    "reply, actions, kinds",
    [
        (SPACES, (), ["no_list"]),
        ("\t" * 4000, (), ["no_list"]),
        (SPACES + "\n" + SPACES, (), ["no_list"]),
        (SPACES + GOOD, (ACTION,), []),
        (GOOD + SPACES, (ACTION,), []),
        ("Reach[red_block]:" + SPACES + "[0, -3, 12, 0, 36, 18, 1]", (ACTION,), []),
        ("Reach[red_block]" + SPACES + ": [0, -3, 12, 0, 36, 18, 1]", (ACTION,), []),
        ("Reach[red_block]: [" + SPACES + "0, -3, 12, 0, 36, 18, 1" + SPACES + "]", (ACTION,), []),
        (SPACES + "\n" + GOOD + "\n" + "\t " * 2000, (ACTION,), []),
        ("Reach[red_block]: [0, -3" + SPACES, (), ["unclosed_list"]),
        ("Reach" + SPACES + "red_block:" + SPACES, (), ["no_list"]),
        (SPACES + ":" + SPACES + "[" + SPACES, (), ["unclosed_list"]),
    ],
    ids=lambda v: repr(v)[:40] if isinstance(v, str) else None,
)
def test_runs_of_whitespace_parse_correctly(reply, actions, kinds):
    r = parse_relative(reply, PLAN[:1], CODEC)
    assert r.actions == actions and [i.kind for i in r.issues] == kinds


def test_a_reply_over_the_size_cap_is_refused_and_one_at_the_cap_parses():
    from dr_core.recompose.prompting.parser import MAX_REPLY_CHARS

    r = parse_relative(GOOD + " " * (1_048_576 - len(GOOD)), PLAN[:1], CODEC)
    assert r.actions == () and [i.kind for i in r.issues] == ["too_long"] and not r.ok
    assert r.issues[0].message.startswith("reply is 1,048,576 characters; the parser reads at most 65,536")
    at_cap = GOOD + " " * (MAX_REPLY_CHARS - len(GOOD))
    assert parse_relative(at_cap, PLAN[:1], CODEC).actions == (ACTION,)


@pytest.mark.parametrize("digit", ["٣", "３", "३"])
def test_digits_of_other_scripts_are_refused(digit):
    reply = f"Reach[red_block]: [0, -{digit}, 12, 0, 36, 18, 1]"
    r = parse_relative(reply, PLAN[:1], CODEC)
    assert r.actions == () and [i.kind for i in r.issues] == ["not_integer"]
    assert f"{digit!r} (U+{ord(digit):04X} " in r.issues[0].message
    assert f"at character {reply.index(digit)} is not one of the digits 0-9" in r.issues[0].message


# The line grammar as a regular expression: exact, but cubic in a run of blanks, so used here
# only as a reference on short replies.
_REFERENCE = re.compile(
    r"(?m)^[ \t]*(?P<label>[^:\n\[]+(?:\[[^\]\n]*\])?)[ \t]*:[ \t]*(?P<list>\[[^\[\]\n]*\]?)"
)


@settings(max_examples=400, deadline=None, database=None)
@given(st.text(alphabet=" \t\n:[],R1-x", max_size=40))
def test_the_line_scanner_matches_the_reference_grammar(reply):
    got = [(x.start, x.end, x.label, x.body) for x in reply_lines(reply)]
    want = [
        (m.start(), m.end(), m.group("label").strip(), m.group("list")) for m in _REFERENCE.finditer(reply)
    ]
    assert got == want


blanks = st.text(alphabet=" \t", max_size=3000)
relative_action = st.tuples(*[st.integers(-99, 99)] * 3, *[st.integers(0, 71)] * 3, st.integers(0, 1))


@settings(max_examples=40, deadline=None, database=None)
@given(st.lists(relative_action, min_size=1, max_size=4), st.data())
def test_any_blank_padding_parses_exactly(actions, data):
    plan = PLAN[: len(actions)]
    lines = []
    for skill, action in zip(plan, actions, strict=False):
        pad = [data.draw(blanks) for _ in range(4)]
        values = ("," + data.draw(blanks)).join(str(v) for v in action)
        lines.append(f"{pad[0]}{skill}{pad[1]}:{pad[2]}[{pad[3]}{values}{pad[3]}]{pad[0]}")
    r = parse_relative("\n".join(lines), plan, CODEC)
    assert r.actions == tuple(actions) and r.issues == ()
