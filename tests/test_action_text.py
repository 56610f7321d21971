"""The action text: one grammar of fields and ranges, one reader, one validator."""

from __future__ import annotations

import pytest

from dr_core.action_text import (
    ACTION_FIELDS,
    MAX_DIGITS,
    STEP_FIELDS,
    ActionGrammar,
    LongNumber,
    action_bounds,
    scan_ints,
    step_bounds,
)
from dr_core.actions import ActionCodec
from dr_core.exceptions import ConfigError

CODEC = ActionCodec.rlbench()  # the paper's RLBench grid: positions 0..99, angles 0..71
SMALL = ActionCodec.rlbench(voxels=50, rot_step_deg=10)  # positions 0..49, angles 0..35


def test_fields_and_ranges_come_from_the_codec():
    assert ACTION_FIELDS[:3] == ("ix", "iy", "iz") and STEP_FIELDS[:3] == ("dx", "dy", "dz")
    assert ACTION_FIELDS[3:] == STEP_FIELDS[3:]
    assert action_bounds(SMALL.upper) == ((0, 49),) * 3 + ((0, 35),) * 3 + ((0, 1),)
    assert step_bounds(SMALL.upper) == ((-49, 49),) * 3 + ((0, 35),) * 3 + ((0, 1),)
    assert ActionGrammar.for_actions(CODEC.upper) is ActionGrammar.for_actions(list(CODEC.upper))
    with pytest.raises(ConfigError, match="7 non-negative ints"):
        ActionGrammar.for_actions((1, 2))


def test_scan_reads_ascii_integers_and_keeps_the_rest_as_written():
    assert scan_ints("[]") == () and scan_ints("[ ]") == ()
    assert scan_ints("[ 1 ,+2, -03, a, ٣]") == (1, 2, -3, "a", "٣")
    long = "1" * (MAX_DIGITS + 1)
    assert scan_ints(f"[{long}]") == (LongNumber(long),)
    assert scan_ints("[,]") == ("", "")


def test_check_names_the_field_and_its_valid_range():
    g = ActionGrammar.for_actions(CODEC.upper)
    assert g.read("[1, 2, 3, 4, 5, 6, 1]", quote="q") == (1, 2, 3, 4, 5, 6, 1)
    arity = g.read("[1, 2]", quote="q")
    assert arity.kind == "wrong_arity"
    assert arity.message == "q has 2 value(s); an action has 7 [ix, iy, iz, iroll, ipitch, iyaw, gripper]"
    out = g.read("[100, 0, 0, 72, 0, 0, 1]", quote="q")
    assert out.kind == "out_of_range"
    assert out.message == "q: ix=100 (valid 0..99); iroll=72 (valid 0..71)"
    assert [p.message for p in out.problems] == [
        "ix=100 is out of range 0..99",
        "iroll=72 is out of range 0..71",
    ]
    bad = g.read("[a, ٣, 0, 0, 0, 0, 1]", quote="q", offset=10)
    assert bad.kind == "not_integer" and "'a', '٣' not an integer" in bad.message
    assert "U+0663" in bad.message and "at character 14" in bad.message


def test_a_long_number_is_out_of_range_in_an_action_and_not_an_integer_in_a_step():
    long = "9" * (MAX_DIGITS + 1)
    action = ActionGrammar.for_actions(CODEC.upper).read(f"[{long}, 0, 0, 0, 0, 0, 1]", quote="q")
    assert action.kind == "out_of_range" and f"ix={long} (valid 0..99)" in action.message
    step = ActionGrammar.for_steps(CODEC.upper).read(f"[{long}, 0, 0, 0, 0, 0, 1]", quote="q")
    assert step.kind == "not_integer" and f"at most {MAX_DIGITS} digits" in step.message
    offsets = ActionGrammar.for_steps(CODEC.upper).read("[-99, 99, -100, 0, 0, 0, 1]", quote="q")
    assert offsets.message == "q: dz=-100 (valid -99..99)"


def test_problems_of_json_values_come_in_field_order():
    g = ActionGrammar.for_actions(CODEC.upper)
    problems = g.problems([100, "1", True, 0, 0, 0, 2])
    assert [(p.field, p.kind) for p in problems] == [
        ("ix", "out_of_range"),
        ("iy", "not_integer"),
        ("iz", "not_integer"),
        ("gripper", "out_of_range"),
    ]
    assert problems[1].message == "iy must be an integer, got '1'"
