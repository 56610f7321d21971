"""The grammar: its regex, JSON-schema pattern, GBNF (read by xgrammar) and automaton accept
exactly the same strings."""

from __future__ import annotations

import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dr_core.actions import ActionCodec
from dr_core.llm.grammar import (
    Automaton,
    Rep,
    alt,
    int_range,
    lit,
    opt,
    seq,
    to_gbnf,
    to_json_pattern,
    to_regex,
)

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid: positions 0..99, angles 0..71


@given(hi=st.integers(0, 1500), v=st.integers(0, 3000))
@settings(max_examples=300, deadline=None)
def test_int_range_accepts_exactly_0_to_hi(hi, v):
    node = int_range(hi)
    expected = v <= hi
    assert bool(re.fullmatch(to_regex(node), str(v))) is expected
    assert Automaton(node).matches(str(v)) is expected


def test_int_range_rejects_leading_zeros_and_signs():
    node = int_range(99)
    a = Automaton(node)
    for s in ["00", "07", "-1", "+1", "", " 1"]:
        assert not a.matches(s)
        assert not re.fullmatch(to_regex(node), s)


_NODE = seq("[", int_range(71), Rep(seq(",", opt(" "), int_range(71)), 0, 3), "]", opt(alt("x", "yz")))


@given(st.text(alphabet="[], 0123456789xyz", max_size=24))
@settings(max_examples=400, deadline=None)
def test_regex_and_automaton_agree(text):
    assert bool(re.fullmatch(to_regex(_NODE), text)) is Automaton(_NODE).matches(text)


def test_regex_escapes_metacharacters_only():
    assert to_regex(lit("a.b[c]")) == r"a\.b\[c\]"
    assert to_regex(lit("x y")) == "x y"  # no "\ ": vLLM's regex engines read it the same


def test_automaton_knows_when_only_the_end_is_left():
    a = Automaton(seq("ab", opt("c")))
    s = a.walk(a.start, "ab")
    assert a.is_accepting(s) and a.can_continue(s)
    s = a.step(s, "c")
    assert a.is_accepting(s) and not a.can_continue(s)
    assert a.step(s, "c") == a.DEAD


# -- the other forms of one grammar: JSON-schema pattern, GBNF -----------------------------------

_LABELS = alt(
    seq(alt("Reach", "Grasp"), "[", alt("cup", "red_block"), "]"),
    seq("Place[", alt("cup", "plate"), ", plate]"),
)


@given(st.text(alphabet="RachGrspPl[]cupedbok_, ", max_size=26))
@settings(max_examples=300, deadline=None)
def test_json_pattern_is_anchored_and_agrees_with_the_automaton(text):
    pattern = to_json_pattern(_LABELS)
    assert pattern.startswith("^(") and pattern.endswith(")$") and "(?:" not in pattern
    # re.search with the anchors: an unanchored alternative (^a|b$) would match inside a longer text.
    assert bool(re.search(pattern, text)) is Automaton(_LABELS).matches(text)


def test_json_pattern_of_a_sequence_needs_no_outer_group():
    assert to_json_pattern(lit("a.b")) == r"^a\.b$"
    pattern = to_json_pattern(_LABELS)
    for text, ok in [("Grasp[cup]", True), ("Place[plate, plate]", True), ("xGrasp[cup]", False),
                     ("Reach[red_block]x", False), ("Place[cup, plate]Grasp[cup]", False)]:  # fmt: skip
        assert bool(re.search(pattern, text)) is ok, text


def test_gbnf_spells_literals_classes_and_repeats():
    g = to_gbnf(seq("[", int_range(71), Rep(seq(",", opt(" "), int_range(71)), 0, 3), "]"))
    assert g.startswith('root ::= "[" ([0-9] | [1-6] [0-9] | "70" | "71")') and "{0,3}" in g
    assert to_gbnf(lit('a"b\\')) == 'root ::= "a\\"b\\\\"\n'


@given(st.text(alphabet="[], 0123456789xyz", max_size=24))
@settings(max_examples=200, deadline=None)
def test_xgrammar_reads_the_gbnf_as_the_automaton_does(text):
    xgr = pytest.importorskip("xgrammar")
    assert xgr.testing._is_grammar_accept_string(to_gbnf(_NODE), text) is Automaton(_NODE).matches(text)


def test_llama_cpp_compiles_the_gbnf():
    llama_cpp = pytest.importorskip("llama_cpp")
    from dr_core.llm import ActionListConstraint, SkillPlanConstraint

    for c in (
        ActionListConstraint(upper=UPPER),
        SkillPlanConstraint(objects=["red_block", "plate", "drawer-2"]),
    ):
        assert llama_cpp.LlamaGrammar.from_string(c.gbnf, verbose=False) is not None
