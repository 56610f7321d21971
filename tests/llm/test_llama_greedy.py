"""Greedy constrained decoding with several tokens per pass (dr_core.llm.llama_greedy): the
grammar's forced runs, prompt-lookup drafts, and that the reply is the token-at-a-time greedy
reply. The model tests run the embedded SmolLM2 on llama.cpp (CI requires it)."""

from __future__ import annotations

import pytest

from dr_core.llm import GenerationSettings, LLMConfigError, system_user
from dr_core.llm.constraints import SkillActionConstraint
from dr_core.llm.llama_cpp_local import FAST_GREEDY_ENV, fast_greedy_default
from dr_core.llm.llama_greedy import LookupConfig, PromptLookup

UPPER = (5, 5, 5, 71, 71, 71, 1)
SKILLS = ["Reach[cup]", "Reach[cup]", "Grasp[cup]", "Lift[cup]"]
SYSTEM = (
    "Write one 'Skill: [dx, dy, dz, iroll, ipitch, iyaw, gripper]' line per plan skill.\n\n"
    "Demonstration 1: pick up the mug\n"
    "Reach[mug]: [0, 0, 5, 0, 36, 18, 1]\nReach[mug]: [0, 0, 1, 0, 36, 18, 1]\n"
    "Grasp[mug]: [0, 0, 1, 0, 36, 18, 0]\nLift[mug]: [0, 0, 5, 0, 36, 18, 0]\n\n"
    "Demonstration 2: pick up the bowl\n"
    "Reach[bowl]: [0, 1, 5, 71, 36, 18, 1]\nReach[bowl]: [0, 1, 1, 71, 36, 18, 1]\n"
    "Grasp[bowl]: [0, 1, 1, 71, 36, 18, 0]\nLift[bowl]: [0, 1, 5, 71, 36, 18, 0]"
)
QUERY = "New task: pick up the cup\nplan: " + ", ".join(SKILLS)
GREEDY = GenerationSettings(max_new_tokens=200, temperature=0.0)


def test_the_forced_text_runs_to_the_first_choice():
    a = SkillActionConstraint(SKILLS[:2], upper=UPPER).automaton()
    assert a.forced(a.start) == "Reach[cup]: ["  # the plan spells the label out
    assert a.forced(a.walk(a.start, "Reach[cup]: [0")) == ","  # no digit after a leading 0
    assert a.forced(a.walk(a.start, "Reach[cup]: [4")) == ","  # 4 is the widest (upper 5)
    assert a.forced(a.walk(a.start, "Reach[cup]: [0, ")) == ""  # a sign or a digit: a choice
    line = "Reach[cup]: [0, 0, 1, 0, 0, 0, 1"
    assert a.forced(a.walk(a.start, line)) == "]\nReach[cup]: ["
    # At the end of the reply the run stops where the reply may end.
    assert a.forced(a.walk(a.start, f"{line}]\n{line}")) == "]"


def test_prompt_lookup_proposes_what_followed_the_latest_match_and_adapts_its_length():
    look = PromptLookup(LookupConfig(min_ngram=2, max_ngram=3, first_draft=2))
    ctx = [7, 1, 2, 3, 8, 1, 2, 3, 9, 5, 1, 2, 3]
    assert look.draft(ctx) == [9, 5]  # the latest earlier [1, 2, 3] is followed by 9, 5
    assert look.draft([4, 4, 6]) == []  # no earlier occurrence of the last tokens
    look.update(proposed=2, kept=2)
    assert look.length == 4  # taken whole: twice as long next time
    look.update(proposed=4, kept=1)
    assert look.length == 2  # one more than the model took
    look.update(proposed=2, kept=0)
    assert look.length == 1


def _reply(client, fast: bool, messages=None):
    client.fast_greedy = fast
    con = SkillActionConstraint(SKILLS, upper=UPPER)
    return client.complete(messages or system_user(SYSTEM, QUERY), GREEDY, con)


def test_several_tokens_per_pass_give_the_token_at_a_time_greedy_reply(llama_embedded):
    try:
        slow = _reply(llama_embedded, fast=False)
        fast = _reply(llama_embedded, fast=True)
    finally:
        llama_embedded.fast_greedy = True
    assert fast.text == slow.text and fast.value == slow.value
    d = llama_embedded.last_decode
    assert d.forced > 0 and d.accepted > 0  # both kinds of extra token were used
    assert d.passes < len(d.tokens) / 2  # fewer than half the passes of a token at a time
    assert fast.completion_tokens == len(d.tokens) and fast.finish_reason == "stop"


def test_logprobs_come_from_the_batched_loop_as_from_the_token_at_a_time_one(llama_embedded):
    """The heat strip's request: every reply token (forced, drafted or chosen) gets the raw top
    alternatives and the grammar's verdict, as the token-at-a-time loop gives them."""
    from dataclasses import replace

    settings = replace(GREEDY, top_logprobs=5)
    con = SkillActionConstraint(SKILLS, upper=UPPER)
    msgs = system_user(SYSTEM, QUERY)
    try:
        llama_embedded.fast_greedy = False
        slow = llama_embedded.complete(msgs, settings, con)
        llama_embedded.fast_greedy = True
        llama_embedded.last_decode = None
        fast = llama_embedded.complete(msgs, settings, con)
    finally:
        llama_embedded.fast_greedy = True
    d = llama_embedded.last_decode
    assert d is not None and d.forced > 0 and d.passes < len(d.tokens) / 2  # the batched loop ran
    assert fast.text == slow.text and len(fast.logprobs) == len(slow.logprobs) > 20
    diffs = []
    for a, b in zip(fast.logprobs, slow.logprobs, strict=True):
        assert (a.token, a.offset, a.allowed_count) == (b.token, b.offset, b.allowed_count)
        diffs.append((abs(a.logprob - b.logprob), abs(a.allowed_mass - b.allowed_mass)))
        # Batched and one-token passes round differently: compare the alternatives that are
        # clearly apart from the rest.
        clear = {x.token for x in b.top if x.logprob > b.top[-1].logprob + 0.1}
        assert clear <= {x.token for x in a.top}, (a, b)
        assert {x.token: x.allowed for x in a.top if x.token in clear} == {
            x.token: x.allowed for x in b.top if x.token in clear
        }
    # Most tokens agree to the 4th digit; a few near-ties to ~0.1 (Q8_0 rounds a batch's
    # activations together).
    assert max(lp for lp, _ in diffs) < 0.3 and max(m for _, m in diffs) < 0.1
    assert sorted(lp for lp, _ in diffs)[len(diffs) // 2] < 0.01


def test_rejected_drafts_leave_nothing_behind_in_the_context(llama_embedded):
    first = _reply(llama_embedded, fast=True)
    d = llama_embedded.last_decode
    assert d.drafted > d.accepted  # some drafts were rejected, and their cache cells dropped
    again = _reply(llama_embedded, fast=True)  # the live context serves the whole prompt
    other = system_user(SYSTEM, QUERY.replace("cup", "glass"))
    llama_embedded.complete(
        other, GREEDY, SkillActionConstraint([s.replace("cup", "glass") for s in SKILLS], upper=UPPER)
    )
    restored = _reply(llama_embedded, fast=True)  # from the saved state of the first request
    llama_embedded.load().reset()
    fresh = _reply(llama_embedded, fast=True)
    assert again.cached_prefix_tokens == restored.cached_prefix_tokens == first.prompt_tokens
    assert first.text == again.text == restored.text == fresh.text


def test_the_decoder_switch_is_validated(monkeypatch):
    monkeypatch.setenv(FAST_GREEDY_ENV, "0")
    assert fast_greedy_default() is False
    monkeypatch.delenv(FAST_GREEDY_ENV)
    assert fast_greedy_default() is True
    monkeypatch.setenv(FAST_GREEDY_ENV, "yes")
    with pytest.raises(LLMConfigError, match="DR_FAST_GREEDY must be 1 or 0, got 'yes'"):
        fast_greedy_default()


def test_a_stop_string_ends_the_reply_as_in_the_token_at_a_time_loop(llama_embedded):
    con = SkillActionConstraint(SKILLS, upper=UPPER)
    settings = GenerationSettings(max_new_tokens=200, temperature=0.0, stop=("\n",))
    texts = {}
    try:
        for fast in (True, False):
            llama_embedded.fast_greedy = fast
            # The raw completion: one line does not validate (the grammar wants four).
            c = llama_embedded._generate(system_user(SYSTEM, QUERY), settings, con)
            texts[fast] = (c.text, c.finish_reason)
    finally:
        llama_embedded.fast_greedy = True
    assert texts[True] == texts[False]
    text, finish = texts[True]
    assert finish == "stop" and text.startswith("Reach[cup]: [") and text.endswith("]") and "\n" not in text
