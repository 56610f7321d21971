"""The reply parser reports every deviation and never invents an action."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from dr_core.actions import ActionCodec
from dr_core.recompose.prompting import parse_actions

CODEC = ActionCodec.rlbench()  # the paper's RLBench grid: positions 0..99, angles 0..71


def kinds(result):
    return [i.kind for i in result.issues]


def test_clean_reply():
    r = parse_actions("[[50, 50, 40, 0, 36, 36, 1], [50, 50, 20, 0, 36, 36, 0]]", CODEC)
    assert r.ok and r.issues == ()
    assert r.actions == ((50, 50, 40, 0, 36, 36, 1), (50, 50, 20, 0, 36, 36, 0))


def test_every_deviation_is_reported_and_nothing_substituted():
    reply = "Sure! Grasp[cup]: [1, 2, 3, 4, 5, 6, 2] [1.5, 2, 3, 4, 5, 6, 1] [1, 2] [1, 2, 3, 4, 5, 6, 1]"
    r = parse_actions(reply, CODEC)
    assert r.actions == ((1, 2, 3, 4, 5, 6, 1),)
    assert kinds(r) == ["prose", "skill_label", "out_of_range", "not_integer", "wrong_arity"]
    assert not r.ok
    msgs = {i.kind: i.message for i in r.issues}
    assert "gripper=2 (valid 0..1)" in msgs["out_of_range"]
    assert "'1.5' not an integer" in msgs["not_integer"]
    assert "has 2 value(s); an action has 7" in msgs["wrong_arity"]


def test_no_list_and_prose():
    r = parse_actions("I cannot help with that.", CODEC)
    assert r.actions == () and kinds(r) == ["no_list", "prose"] and not r.ok


def test_out_of_range_positions_and_rotations():
    r = parse_actions("[[100, 0, 0, 0, 0, 0, 1], [0, 0, 0, 72, 0, -1, 1]]", CODEC)
    assert r.actions == ()
    assert "ix=100 (valid 0..99)" in r.issues[0].message
    assert "iroll=72 (valid 0..71); iyaw=-1 (valid 0..71)" in r.issues[1].message


def test_truncated_reply():
    r = parse_actions("[[1, 2, 3, 4, 5, 6, 1], [1, 2, 3", CODEC)
    assert r.actions == ((1, 2, 3, 4, 5, 6, 1),)
    assert kinds(r) == ["unclosed_list"] and "'[1, 2, 3'" in r.issues[0].message


def test_too_many_actions():
    r = parse_actions("[[1,2,3,4,5,6,1],[1,2,3,4,5,6,0],[1,2,3,4,5,6,1]]", CODEC, max_actions=2)
    assert len(r.actions) == 2 and kinds(r) == ["too_many"]
    assert "3 actions, at most 2 allowed; dropped the last 1" in r.issues[0].message


def test_an_action_count_other_than_the_plan_length_is_a_warning_naming_both():
    reply = "[" + ", ".join(["[1, 2, 3, 4, 5, 6, 1]"] * 10) + "]"
    r = parse_actions(reply, CODEC, plan_skills=7)
    assert r.ok and kinds(r) == ["plan_mismatch"]  # a warning: the actions still run
    assert "10 action(s) against a 7-skill plan" in r.issues[0].message
    assert r.summary().splitlines()[0] == "10 action(s), 0 error(s), 1 warning(s)"
    assert "expected 7" in r.summary()
    short = parse_actions("[[1, 2, 3, 4, 5, 6, 1]]", CODEC, plan_skills=3)
    assert "1 action(s) against a 3-skill plan: fewer" in short.issues[0].message
    assert parse_actions(reply, CODEC, plan_skills=10).issues == ()  # one action per skill: clean
    assert parse_actions(reply, CODEC).issues == ()  # no plan known: nothing to compare
    # A result parsed without the plan gets the check later, once (not twice).
    later = parse_actions(reply, CODEC).against_plan(7).against_plan(7)
    assert kinds(later) == ["plan_mismatch"] and later.to_dict()["issues"][0]["kind"] == "plan_mismatch"
    none = parse_actions("no actions", CODEC, plan_skills=7)
    assert none.issues[0].kind == "no_list"  # no count to compare


def test_code_fences_are_formatting_not_prose():
    r = parse_actions("```json\n[[1, 2, 3, 4, 5, 6, 1]]\n```", CODEC)
    assert r.ok and r.issues == ()


def test_skill_label_echo_is_a_warning():
    r = parse_actions("(Grasp[cup], [1, 2, 3, 4, 5, 6, 0])", CODEC)
    assert r.ok and kinds(r) == ["skill_label"]


action = st.tuples(*[st.integers(0, 99)] * 3, *[st.integers(0, 71)] * 3, st.integers(0, 1))


@given(st.lists(action, min_size=1, max_size=10), st.sampled_from([", ", ",", "\n", " "]))
def test_any_valid_list_parses_exactly(actions, sep):
    reply = "[" + sep.join("[" + ", ".join(map(str, a)) + "]" for a in actions) + "]"
    r = parse_actions(reply, CODEC)
    assert r.ok and r.actions == tuple(actions)


OTHER_DIGITS = ["٣", "３", "३", "𝟑", "߃"]  # Arabic-Indic, fullwidth, Devanagari, maths, NKo: all "3"


@given(st.sampled_from(OTHER_DIGITS), st.integers(0, 6))
def test_digits_of_other_scripts_are_refused_by_name_and_position(digit, k):
    values = ["1"] * 7
    values[k] = f"1{digit}"
    reply = "[" + ", ".join(values) + "]"
    r = parse_actions(reply, CODEC)
    assert r.actions == () and kinds(r) == ["not_integer"]
    message = r.issues[0].message
    assert f"{digit!r} (U+{ord(digit):04X} " in message
    assert f"at character {reply.index(digit)} is not one of the digits 0-9" in message


def test_a_reply_over_the_size_cap_is_refused_unread():
    from dr_core.recompose.prompting.parser import MAX_REPLY_CHARS

    action = "[1, 2, 3, 4, 5, 6, 0]"
    at_cap = action + " " * (MAX_REPLY_CHARS - len(action))
    assert parse_actions(at_cap, CODEC).actions == ((1, 2, 3, 4, 5, 6, 0),)
    r = parse_actions(action + " " * 1_048_576, CODEC)
    assert r.actions == () and kinds(r) == ["too_long"] and not r.ok
    assert r.issues[0].message.startswith(
        f"reply is {1_048_576 + len(action):,} characters; the parser reads at most 65,536"
    )
