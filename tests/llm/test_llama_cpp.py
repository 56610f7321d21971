"""The llama.cpp backend on the embedded SmolLM2 (re-encoded as Q8_0): grammars, prefix states,
limits. CI sets DR_REQUIRE_LLAMA_CPP=1, so these tests fail there instead of skipping."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from dr_core.actions import ActionCodec
from dr_core.llm import (
    ActionListConstraint,
    GenerationSettings,
    LLMConfigError,
    LLMError,
    SkillPlanConstraint,
    system_user,
)
from dr_core.llm.llama_cpp_local import LlamaCppClient, PrefixStateCache, common_prefix

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid: positions 0..99, angles 0..71

SYSTEM = (
    "You are a Franka Panda robot with a parallel gripper. Demonstrations are given as "
    "[instruction, observation] > [7-dim action_1, ..., action_N]. Output only the action list.\n"
    "[pick up the red cube, {red_cube: [52, 40, 3]}] > "
    "[[52, 40, 12, 36, 18, 36, 1], [52, 40, 3, 36, 18, 36, 0]]"
)
GREEDY = GenerationSettings(max_new_tokens=64, temperature=0.0)


def test_constrained_reply_is_valid_and_enforced_by_token_masks(llama_embedded):
    con = ActionListConstraint(upper=UPPER, max_actions=2)
    c = llama_embedded.complete(
        system_user(SYSTEM, "[pick up the blue cube, {blue_cube: [30, 60, 3]}] >"), GREEDY, con
    )
    assert c.guided == "logits" and c.attempts == 1
    assert 1 <= len(c.value) <= 2 and all(len(a) == 7 for a in c.value)
    assert c.backend == "embedded" and c.model.endswith("@llama.cpp-q8_0")
    assert c.prompt_tokens and c.completion_tokens and c.finish_reason == "stop"


def test_plan_grammar_with_object_pairs_is_enforced(llama_embedded):
    con = SkillPlanConstraint(objects=["red_block", "plate"], max_steps=4)
    r = llama_embedded.complete(
        system_user("Plan robot skills as Verb[object] labels.", "Put the red block on the plate.\nPlan:"),
        GenerationSettings(max_new_tokens=60, temperature=0.0),
        con,
    )
    assert 1 <= len(r.value) <= 4
    for label in r.value:
        assert set(label.objects) <= {"red_block", "plate"}
        assert len(set(label.objects)) == len(label.objects)  # never Verb[a, a]


def test_shared_prefixes_come_from_the_live_cache_and_from_saved_states(llama_embedded):
    a = system_user(SYSTEM, "[pick up the blue cube, {blue_cube: [30, 60, 3]}] >")
    b = system_user(SYSTEM, "[pick up the green cube, {green_cube: [70, 20, 3]}] >")
    con = ActionListConstraint(upper=UPPER, max_actions=2)
    ids = llama_embedded.prompt_tokens(a)
    first = llama_embedded.complete(a, GREEDY, con)
    second = llama_embedded.complete(b, GREEDY, con)
    # The system part is shared with the request just before (llama.cpp's live KV cache).
    assert second.cached_prefix_tokens >= common_prefix(ids, llama_embedded.prompt_tokens(b)) > 60
    # Asking `a` again restores its saved state: the whole prompt is served, only the reply runs.
    again = llama_embedded.complete(a, GenerationSettings(max_new_tokens=64, temperature=0.0, seed=7), con)
    assert again.cached_prefix_tokens == first.prompt_tokens == len(ids)
    assert again.value  # a valid reply (near-tied logits may differ: the sums run in another order)


def test_replies_say_how_much_of_their_time_was_prefill(llama_embedded):
    """Both decoding loops time the prompt's evaluation apart from the reply's: the fast greedy
    one and llama-cpp-python's own (sampling)."""
    msgs = system_user(SYSTEM, "[pick up the red cube, {red_cube: [40, 50, 3]}] >")
    con = ActionListConstraint(upper=UPPER, max_actions=2)
    sampled = GenerationSettings(max_new_tokens=64, temperature=0.7, seed=3)
    for settings in (GREEDY, sampled):
        c = llama_embedded.complete(msgs, settings, con)
        assert c.prefill_s is not None and 0 < c.prefill_s < c.latency_s, (settings, c)
        assert c.to_dict()["prefill_s"] == c.prefill_s


def test_a_prompt_longer_than_the_context_names_the_limit(llama_embedded):
    small = LlamaCppClient(llama_embedded.model_file(), n_ctx=256, threads=1)
    with pytest.raises(LLMError, match=r"more than the context of 256; use fewer demos"):
        small.complete(system_user(SYSTEM * 4, "go"), GREEDY)


def test_count_tokens_uses_the_gguf_tokenizer(llama_embedded):
    n = llama_embedded.count_tokens("[52, 40, 12]")
    assert 8 <= n <= 12  # SmolLM2 spends one token per digit


def test_the_q8_0_file_is_made_once_in_the_user_cache(llama_embedded):
    from dr_core.llm.embedded import embedded_q8_path

    p = embedded_q8_path()
    assert p.is_file() and p.suffix == ".gguf" and "Q8_0" in p.name
    before = p.stat().st_mtime_ns
    assert embedded_q8_path() == p and p.stat().st_mtime_ns == before


def test_bad_settings_are_refused_with_the_valid_range(tmp_path):
    f = tmp_path / "m.gguf"
    f.write_bytes(b"GGUF")
    with pytest.raises(LLMConfigError, match="needs model="):
        LlamaCppClient("")
    with pytest.raises(LLMConfigError, match="n_ctx must be >= 256"):
        LlamaCppClient(str(f), n_ctx=16)
    with pytest.raises(LLMConfigError, match="threads must be >= 1"):
        LlamaCppClient(str(f), threads=0)


def _state(nbytes: int) -> SimpleNamespace:
    return SimpleNamespace(llama_state_size=nbytes, scores=SimpleNamespace(nbytes=0))


def test_state_cache_finds_the_longest_prefix_and_evicts_least_recently_used():
    cache = PrefixStateCache(capacity_bytes=250)
    cache.put([1, 2, 3, 4], _state(100))
    cache.put([1, 2, 9], _state(100))
    state, n = cache.best([1, 2, 3, 4, 5])
    assert n == 4 and state.llama_state_size == 100
    cache.put([7, 7], _state(100))  # over budget: the least recently used ([1, 2, 9]) goes
    assert len(cache) == 2 and cache.best([1, 2, 9])[1] == 2
    assert cache.best([5]) == (None, 0)


@pytest.mark.parametrize("path", ["greedy", "sampled"])
def test_decoding_reports_its_token_count_as_it_goes(llama_embedded, path):
    """The count the dashboard's stage line shows ("decoded n of at most N tokens"), from the
    fast greedy loop and from llama-cpp-python's own (sampled replies, unconstrained ones)."""
    seen: list[tuple[int, int]] = []
    llama_embedded.on_progress = lambda n, limit: seen.append((n, limit))
    try:
        if path == "greedy":
            c = llama_embedded.complete(
                system_user(SYSTEM, "[pick up the blue cube, {blue_cube: [30, 60, 3]}] >"),
                GREEDY,
                ActionListConstraint(upper=UPPER, max_actions=2),
            )
        else:
            c = llama_embedded.complete(
                system_user(SYSTEM, "Describe a kitchen."),
                GenerationSettings(max_new_tokens=24, temperature=0.7, seed=3),
            )
    finally:
        llama_embedded.on_progress = None
    counts = [n for n, _ in seen[:-1]]
    assert seen[-1] == (-1, seen[-1][1]) and llama_embedded.decode_progress() is None  # finished
    assert counts and counts == sorted(counts) and {limit for _, limit in seen} == {seen[0][1]}
    assert 0 < max(counts) <= c.completion_tokens <= seen[0][1]
