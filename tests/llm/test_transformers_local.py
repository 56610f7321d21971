"""The local transformers backend on a tiny random Llama saved to disk (the real load and
generate path), including constrained decoding and prefix KV-cache reuse."""

from __future__ import annotations

import pytest

from dr_core.actions import ActionCodec
from dr_core.llm import (
    ActionListConstraint,
    BackendUnavailableError,
    ChatMessage,
    GenerationSettings,
    LLMConfigError,
    SkillPlanConstraint,
    make_llm,
    system_user,
)

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid: positions 0..99, angles 0..71

pytest.importorskip("torch")
pytest.importorskip("transformers")

GREEDY = GenerationSettings(max_new_tokens=24, temperature=0.0)
SYSTEM = "Demonstrations: " + " ".join(f"[[{i}, 40, 30, 36, 18, 36, 1]]" for i in range(20))


def test_generates_from_a_local_folder(tiny_llama_dir):
    c = make_llm(f"transformers:{tiny_llama_dir}", device="cpu")
    r = c.complete(system_user("sys", "hello"), GREEDY)
    assert isinstance(r.text, str) and r.completion_tokens and r.prompt_tokens > 5
    assert r.backend == "transformers" and r.finish_reason in ("stop", "length")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_constrained_sampling_is_always_valid(tiny_llama_dir, seed):
    # A random model samples anything; the logits processor keeps it in the grammar.
    c = make_llm(f"transformers:{tiny_llama_dir}", device="cpu", prefix_cache=False)
    s = GenerationSettings(max_new_tokens=200, temperature=1.0, seed=seed)
    r = c.complete(system_user("sys", "act"), s, ActionListConstraint(upper=UPPER, max_actions=2))
    assert r.guided == "logits" and r.attempts == 1
    assert 1 <= len(r.value) <= 2
    plan = c.complete(
        system_user("sys", "plan"), s, SkillPlanConstraint(objects=["cup", "plate"], max_steps=3)
    )
    assert all(o in ("cup", "plate") for lab in plan.value for o in lab.objects)


def test_prefix_reuse_gives_the_same_reply_as_a_cold_start(tiny_llama_dir):
    warm = make_llm(f"transformers:{tiny_llama_dir}", device="cpu")
    cold = make_llm(f"transformers:{tiny_llama_dir}", device="cpu", prefix_cache=False)
    first = warm.complete(system_user(SYSTEM, "step 1: the cube is at [50, 40, 3]"), GREEDY)
    assert first.cached_prefix_tokens == 0
    later = warm.complete(system_user(SYSTEM, "step 2: the cube is at [51, 41, 9]"), GREEDY)
    n_system = warm.count_tokens(SYSTEM)
    assert later.cached_prefix_tokens >= n_system  # the whole demo part came from the cache
    reference = cold.complete(system_user(SYSTEM, "step 2: the cube is at [51, 41, 9]"), GREEDY)
    assert reference.cached_prefix_tokens == 0
    assert later.text == reference.text  # reuse changes the latency, never the reply


def test_same_seed_same_sample(tiny_llama_dir):
    c = make_llm(f"transformers:{tiny_llama_dir}", device="cpu", prefix_cache=False)
    s = GenerationSettings(max_new_tokens=12, temperature=1.0, seed=5)
    assert c.complete(system_user("a", "b"), s).text == c.complete(system_user("a", "b"), s).text


def test_errors(tmp_path, tiny_llama_dir):
    with pytest.raises(
        BackendUnavailableError, match="not a local folder and is not in the local Hugging Face cache"
    ):
        make_llm("transformers:nobody/no-such-model", device="cpu").complete(system_user("a", "b"))
    img = ChatMessage(role="user", content="x", images=(b"\x89PNG",))
    with pytest.raises(LLMConfigError, match="is a text model; images need a vision backend"):
        make_llm(f"transformers:{tiny_llama_dir}", device="cpu").complete([img])
    with pytest.raises(LLMConfigError, match="a system message may only come first"):
        make_llm(f"transformers:{tiny_llama_dir}", device="cpu").complete(
            [ChatMessage(role="user", content="a"), ChatMessage(role="system", content="b")]
        )


def test_stop_strings_end_the_reply(tiny_llama_dir):
    c = make_llm(f"transformers:{tiny_llama_dir}", device="cpu", prefix_cache=False)
    free = c.complete(system_user("a", "b"), GenerationSettings(max_new_tokens=30, temperature=0.0))
    if len(free.text) < 4:
        pytest.skip("the random model ended at once")
    stop = free.text[2:4]
    r = c.complete(
        system_user("a", "b"), GenerationSettings(max_new_tokens=30, temperature=0.0, stop=(stop,))
    )
    assert stop not in r.text and free.text.startswith(r.text)


def test_a_failing_generate_becomes_an_llm_error_and_drops_the_cache(tiny_llama_dir, monkeypatch):
    from dr_core.llm import LLMError

    c = make_llm(f"transformers:{tiny_llama_dir}", device="cpu")
    c.complete(system_user(SYSTEM, "a"), GREEDY)
    lm, _ = c.load()

    def boom(*a, **kw):
        raise RuntimeError("out of memory")

    monkeypatch.setattr(lm, "generate", boom)
    with pytest.raises(LLMError, match="generation failed \\(RuntimeError: out of memory\\)"):
        c.complete(system_user(SYSTEM, "b"), GREEDY)
    assert c._cache is None
