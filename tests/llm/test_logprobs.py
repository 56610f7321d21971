"""Token probabilities on every backend (real llama.cpp on the embedded SmolLM2, a tiny
transformers model, the OpenAI stub), across the worker pipe and record/replay, and their
mapping to action integers."""

from __future__ import annotations

import math
import pickle

import pytest

from dr_core.llm import ActionListConstraint, GenerationSettings, LLMConfigError, system_user
from dr_core.llm.base import BaseClient, Completion, request_key
from dr_core.llm.logprobs import (
    LogprobsClient,
    TokenAlternative,
    TokenLogprobs,
    action_integers,
)
from dr_core.llm.memo import MemoClient
from dr_core.llm.recording import RecordingClient

SYSTEM = (
    "You are a Franka Panda robot with a parallel gripper. Demonstrations are given as "
    "[instruction, observation] > [7-dim action_1, ..., action_N]. Output only the action list.\n"
    "[pick up the red cube, {red_cube: [52, 40, 3]}] > [[52, 40, 12, 36, 18, 36, 1]]"
)
QUERY = "[pick up the blue cube, {blue_cube: [30, 60, 3]}] >"
UPPER = (99, 99, 99, 71, 71, 71, 1)


def check_local(c: Completion, con: ActionListConstraint, k: int) -> None:
    """What every local backend must give: one entry per token, spelling the reply, the drawn
    token allowed by the grammar, and one integer per action field with its range."""
    lp = c.logprobs
    assert lp is not None and len(lp) >= len(c.text) // 4
    assert "".join(t.token for t in lp) == c.text
    for t in lp:
        assert len(t.top) == k and t.top == tuple(sorted(t.top, key=lambda a: -a.logprob))
        assert t.logprob <= t.top[0].logprob + 1e-9  # nothing beats the best alternative
        assert t.allowed_count is not None and t.allowed_count >= 1 and 0 < t.allowed_mass <= 1 + 1e-6
        assert c.text[t.offset :].startswith(t.token)
        mine = [a for a in t.top if a.token == t.token]
        assert all(a.allowed for a in mine)  # the drawn token was inside the grammar
    ints = action_integers(c.text, lp, con.upper)
    assert [i.value for i in ints] == [v for a in c.value for v in a]
    for i in ints:
        assert (i.low, i.high) == (0, con.upper[i.field]) and 0 < i.prob <= 1
        assert i.alternatives and i.alternatives == tuple(sorted(i.alternatives, key=lambda a: -a.prob))
        assert all(a.prob >= i.prob - 1e-9 for a in i.alternatives if a.text == str(i.value))


def test_llama_cpp_gives_raw_top_alternatives_and_the_grammar_verdict(llama_embedded):
    con = ActionListConstraint(upper=UPPER, max_actions=1)
    s = GenerationSettings(max_new_tokens=40, temperature=0.0, top_logprobs=5)
    c = llama_embedded.complete(system_user(SYSTEM, QUERY), s, con)
    check_local(c, con, 5)
    # The first token: the model would rather write prose; the grammar only lets "[" through.
    first = c.logprobs[0]
    assert first.token == "[" and first.allowed_count <= 2  # "[" and "[["
    assert any(a.allowed is False for a in first.top)
    # Off by default: nothing recorded, the same reply.
    plain = llama_embedded.complete(
        system_user(SYSTEM, QUERY), GenerationSettings(max_new_tokens=40, temperature=0.0), con
    )
    assert plain.logprobs is None and plain.text == c.text


def test_transformers_gives_them_too_constrained_and_free(tiny_llama_dir):
    from dr_core.llm import make_llm

    client = make_llm(f"transformers:{tiny_llama_dir}", device="cpu", prefix_cache=False)
    con = ActionListConstraint(upper=UPPER, max_actions=1)
    c = client.complete(
        system_user("sys", "act"), GenerationSettings(max_new_tokens=60, temperature=0.0, top_logprobs=3), con
    )
    check_local(c, con, 3)
    free = client.complete(
        system_user("sys", "act"), GenerationSettings(max_new_tokens=8, temperature=1.0, top_logprobs=2)
    )
    assert free.logprobs and len(free.logprobs) <= free.completion_tokens
    assert all(a.allowed is None and t.allowed_count is None for t in free.logprobs for a in t.top)


def _content(tokens):
    return {
        "content": [
            {
                "token": t,
                "logprob": lp,
                "top_logprobs": [{"token": t, "logprob": lp}, {"token": "9", "logprob": -3.0}],
            }
            for t, lp in tokens
        ]
    }


def test_openai_logprobs_are_read_and_a_refusal_is_not_a_failure(stub, chat_reply):
    from dr_core.llm.openai_compat import OpenAICompatClient

    text = "[[5, 1, 2, 3, 4, 5, 1]]"
    lps = {1: -0.5, 3: -0.2, 13: -1.0}  # the first ix and iy digits, and the gripper
    pieces = ["[[", "5", ", ", "1", ", ", "2", ", ", "3", ", ", "4", ", ", "5", ", ", "1", "]]"]
    toks = [(t, lps.get(i, 0.0)) for i, t in enumerate(pieces)]
    body = chat_reply(text)
    body["choices"][0]["logprobs"] = _content(toks)
    srv = stub([{"body": body}])
    cl = OpenAICompatClient(base_url=srv.url, model="m", guided="off")
    con = ActionListConstraint(upper=UPPER, max_actions=1)
    c = cl.complete(system_user("s", "u"), GenerationSettings(top_logprobs=2), con)
    sent = srv.requests[-1]["body"]
    assert sent["logprobs"] is True and sent["top_logprobs"] == 2
    assert [t.token for t in c.logprobs] == [t for t, _ in toks] and c.logprobs[1].offset == 2
    ints = action_integers(c.text, c.logprobs, UPPER)
    assert ints[0].value == 5 and math.isclose(ints[0].prob, math.exp(-0.5))
    assert ints[6].value == 1 and [(a.text, a.inside) for a in ints[6].alternatives] == [
        ("1", True),
        ("9", False),
    ]
    assert c.logprobs[1].top[0].allowed is None  # the server's grammar: no verdict
    # A server that refuses the field (HTTP 400) is asked again without it, and not asked again.
    srv2 = stub(
        [{"status": 400, "body": {"error": {"message": "logprobs unsupported"}}}, {"body": chat_reply(text)}]
    )
    cl2 = OpenAICompatClient(base_url=srv2.url, model="m", guided="off", http_retries=0)
    c2 = cl2.complete(system_user("s", "u"), GenerationSettings(top_logprobs=2), con)
    assert c2.value == ((5, 1, 2, 3, 4, 5, 1),) and c2.logprobs is None
    assert "logprobs" in srv2.requests[0]["body"] and "logprobs" not in srv2.requests[1]["body"]
    cl2.complete(system_user("s", "u2"), GenerationSettings(top_logprobs=2), con)
    assert "logprobs" not in srv2.requests[2]["body"]


def _lp(pieces):
    """TokenLogprobs for (token, logprob, [(alt, logprob), ...]) pieces, offsets from the texts."""
    out, off = [], 0
    for tok, lp, alts in pieces:
        top = tuple(TokenAlternative(a, b, True) for a, b in [(tok, lp), *alts])
        out.append(TokenLogprobs(tok, lp, tuple(sorted(top, key=lambda a: -a.logprob)), off))
        off += len(tok)
    return tuple(out)


def test_a_number_over_several_tokens_is_aggregated_by_the_chain_rule():
    ln = math.log
    text = "[[57, 0, 0, 0, 0, 0, 1]]"
    pieces = [
        ("[[", 0.0, []),
        ("5", ln(0.6), [("4", ln(0.3))]),
        ("7", ln(0.5), [("2", ln(0.25)), (",", ln(0.2))]),
    ]
    pieces += [(c, 0.0, []) for c in ", 0, 0, 0, 0, 0, 1]]"]
    ints = action_integers(text, _lp(pieces), UPPER, k=5)
    first = ints[0]
    assert first.value == 57 and first.tokens == (1, 2) and math.isclose(first.prob, 0.3)
    alts = {a.text: a.prob for a in first.alternatives}
    # 57: 0.6 * 0.5; 4…: 0.3 (its later digits unseen); 52: 0.6 * 0.25; 5 (ends early): 0.6 * 0.2
    assert alts.keys() == {"57", "4…", "52", "5"}
    assert math.isclose(alts["57"], 0.3) and math.isclose(alts["4…"], 0.3)
    assert math.isclose(alts["52"], 0.15) and math.isclose(alts["5"], 0.12)
    assert [i.field for i in ints] == list(range(7)) and ints[6].high == 1
    assert action_integers("no list", (), UPPER) == ()


class _Scripted(BaseClient):
    name, model = "scripted", "script"

    def _generate(self, messages, settings, constraint):
        lp = (
            _lp([(c, -0.1, [("x", -3.0)]) for c in "[[1, 2, 3, 4, 5, 6, 1]]"])
            if settings.top_logprobs
            else None
        )
        return Completion(text="[[1, 2, 3, 4, 5, 6, 1]]", model=self.model, backend=self.name, logprobs=lp)


def test_logprobs_survive_the_worker_pipe_record_replay_and_the_memo(tmp_path):
    con = ActionListConstraint(upper=UPPER, max_actions=1)
    msgs = system_user("s", "u")
    c = LogprobsClient(_Scripted(), 2).complete(msgs, GenerationSettings(temperature=0.0), con)
    assert c.logprobs and c.logprobs[0].top[1].token == "x"
    assert pickle.loads(pickle.dumps(c)).logprobs == c.logprobs  # what WorkerLLM sends back
    rec = RecordingClient(_Scripted(), tmp_path / "r.jsonl")
    s = GenerationSettings(temperature=0.0, top_logprobs=2)
    first = rec.complete(msgs, s, con)
    again = RecordingClient(_Scripted(), tmp_path / "r.jsonl", mode="replay").complete(msgs, s, con)
    assert again.replayed and again.logprobs == first.logprobs and again.value == first.value
    memo = MemoClient(_Scripted())
    assert memo.complete(msgs, GenerationSettings(temperature=0.0), con).logprobs is None
    assert memo.complete(msgs, s, con).logprobs == first.logprobs  # a separate memo entry
    assert memo.hits == 0


def test_settings_keep_old_record_keys_and_check_the_count():
    plain = GenerationSettings()
    assert "top_logprobs" not in plain.to_dict()
    key = dict(backend="b", model="m", messages=system_user("s", "u"), constraint=None)
    assert request_key(settings=plain, **key) != request_key(
        settings=GenerationSettings(top_logprobs=5), **key
    )
    assert GenerationSettings.from_dict(GenerationSettings(top_logprobs=5).to_dict()).top_logprobs == 5
    with pytest.raises(LLMConfigError, match="top_logprobs must be in 0..20"):
        GenerationSettings(top_logprobs=21)


def test_a_sign_alternative_starts_a_negative_number_inside_a_signed_range():
    """The relative style's offsets are signed: a "-" where a number starts is the start of a
    negative offset (allowed in -99..99), not a stray token outside the range."""
    ln = math.log
    text = "[[5, 0, 0, 0, 0, 0, 1]]"
    pieces = [("[[", 0.0, []), ("5", ln(0.7), [("-", ln(0.2)), ("-3", ln(0.05))])]
    pieces += [(c, 0.0, []) for c in ", 0, 0, 0, 0, 0, 1]]"]
    signed = action_integers(text, _lp(pieces), UPPER, lower=(-99, -99, -99, 0, 0, 0, 0))
    alts = {a.text: a for a in signed[0].alternatives}
    assert alts.keys() == {"5", "-…", "-3"}
    assert alts["-…"].inside and alts["-3"].inside and math.isclose(alts["-…"].prob, 0.2)
    unsigned = action_integers(text, _lp(pieces), UPPER)
    assert not {a.text: a for a in unsigned[0].alternatives}["-…"].inside  # 0..99 has no negatives
