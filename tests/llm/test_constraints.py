"""Action and skill-label constraints: regexes, validation messages, and the logits processor
driving decoding with random logits over a real byte-level tokenizer."""

from __future__ import annotations

import json
import random
import re

import pytest

from dr_core.actions import ActionCodec
from dr_core.decompose.skills import SkillLabel
from dr_core.llm import (
    ActionListConstraint,
    ConstraintViolation,
    LLMConfigError,
    SkillActionConstraint,
    SkillLabelConstraint,
    SkillPlanConstraint,
)

UPPER = ActionCodec.rlbench().upper  # the paper's RLBench grid: positions 0..99, angles 0..71


def _action_text(acts, sep=", "):
    return "[" + sep.join("[" + sep.join(map(str, a)) + "]" for a in acts) + "]"


def test_action_regex_and_validate_agree_on_random_lists():
    c = ActionListConstraint(upper=UPPER, max_actions=4)
    rng = random.Random(0)
    for _ in range(200):
        acts = [[rng.randint(0, u) for u in c.upper] for _ in range(rng.randint(1, 4))]
        text = _action_text(acts, rng.choice([", ", ","]))
        assert re.fullmatch(c.regex, text)
        assert c.automaton().matches(text)
        assert c.validate(text) == tuple(tuple(a) for a in acts)


def test_action_ranges_come_from_the_codec():
    c = ActionListConstraint(upper=ActionCodec.rlbench(voxels=50, rot_step_deg=10).upper)
    assert c.upper == (49, 49, 49, 35, 35, 35, 1)
    assert not c.automaton().matches("[[50, 0, 0, 0, 0, 0, 0]]")
    assert c.automaton().matches("[[49, 0, 0, 35, 0, 0, 1]]")


@pytest.mark.parametrize(
    ("reply", "message"),
    [
        ("[[100, 0, 0, 0, 0, 0, 1]]", "ix=100 is out of range 0..99"),
        ("[[1, 2, 3, 4, 5, 72, 1]]", "iyaw=72 is out of range 0..71"),
        ("[[1, 2, 3, 4, 5, 6]]", "action 1 must be a list of 7 integers, got 6"),
        ("[[1, 2, 3, 4, 5, 6, 1.5]]", "gripper must be an integer"),
        ("move to the cube", "no list found"),
        ("[[1, 2, 3", "not a list of 7-integer lists"),
        ("[[1,2,3,4,5,6,1],[1,2,3,4,5,6,1],[1,2,3,4,5,6,1]]", "expected 1 to 2 actions, got 3"),
    ],
)
def test_action_validation_names_the_problem(reply, message):
    with pytest.raises(ConstraintViolation, match=re.escape(message)):
        ActionListConstraint(upper=UPPER, max_actions=2).validate(reply)


def test_action_validation_leniency():
    c = ActionListConstraint(upper=UPPER)
    assert c.validate("```json\n[[1, 2, 3, 4, 5, 6, 1]]\n```") == ((1, 2, 3, 4, 5, 6, 1),)
    assert c.validate("Actions: [[1, 2, 3, 4, 5, 6, 1]].") == ((1, 2, 3, 4, 5, 6, 1),)
    assert c.validate("[1, 2, 3, 4, 5, 6, 1]") == ((1, 2, 3, 4, 5, 6, 1),)
    with pytest.raises(ConstraintViolation):
        ActionListConstraint(upper=UPPER, lenient=False).validate("Actions: [[1, 2, 3, 4, 5, 6, 1]]")


def test_feedback_says_what_is_valid():
    fb = ActionListConstraint(upper=UPPER, max_actions=3).feedback("ix=100 is out of range 0..99")
    assert "ix=100 is out of range" in fb and "1 to 3 actions" in fb and "nothing else" in fb


def test_constructor_errors_name_valid_values():
    with pytest.raises(LLMConfigError, match="min_actions <= max_actions"):
        ActionListConstraint(upper=UPPER, max_actions=0)
    with pytest.raises(LLMConfigError, match="7 non-negative ints"):
        ActionListConstraint(upper=(1, 2))
    with pytest.raises(LLMConfigError, match="at least one scene object"):
        SkillPlanConstraint(objects=[])
    with pytest.raises(LLMConfigError, match="cannot appear in a skill label"):
        SkillLabelConstraint(objects=["red block"])


def test_plan_grammar_respects_arity_and_scene_objects():
    c = SkillPlanConstraint(objects=["red_block", "plate"], max_steps=5)
    a = c.automaton()
    ok = "Reach[red_block], Grasp[red_block], Place[red_block, plate], Release[red_block]"
    assert a.matches(ok) and re.fullmatch(c.regex, ok)
    assert c.validate(ok)[2] == SkillLabel(verb="Place", objects=("red_block", "plate"))
    for bad in ["Place[red_block]", "Grasp[cup]", "Fly[plate]", "Reach[red_block, plate]", "grasp[plate]"]:
        assert not a.matches(bad), bad
    assert not a.matches(", ".join(["Reach[plate]"] * 6))  # more than max_steps


@pytest.mark.parametrize(
    ("reply", "message"),
    [
        ("Grasp[cup]", "object(s) ['cup'] are not in the scene; scene objects: red_block, plate"),
        ("Fly[plate]", "unknown verb 'Fly'"),
        ("Place[red_block]", "Place takes 2 object(s)"),
    ],
)
def test_plan_validation_messages(reply, message):
    with pytest.raises(ConstraintViolation, match=re.escape(message)):
        SkillPlanConstraint(objects=["red_block", "plate"]).validate(reply)


def test_plan_validation_accepts_a_plan_prefix_and_arrows():
    c = SkillPlanConstraint(objects=["cup"])
    assert [str(x) for x in c.validate("Plan: Reach[cup] -> Grasp[cup]")] == ["Reach[cup]", "Grasp[cup]"]


def test_single_label_lenient_extraction():
    c = SkillLabelConstraint(objects=["cup", "plate"])
    assert str(c.validate("The skill is Grasp[cup].")) == "Grasp[cup]"
    assert str(c.validate("Place[cup, plate]")) == "Place[cup, plate]"
    with pytest.raises(ConstraintViolation, match="found 2 valid labels"):
        c.validate("Either Grasp[cup] or Grasp[plate]")
    with pytest.raises(ConstraintViolation):
        SkillLabelConstraint(objects=["cup"], lenient=False).validate("The skill is Grasp[cup].")


# -- the logits processor, over a real tokenizer, with random logits --------------------------


def _tok():
    pytest.importorskip("transformers")
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("tiny_models", Path(__file__).with_name("tiny_models.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.tiny_tokenizer()


def _decode_randomly(constraint, tok, seed, max_steps=400, engine="masks"):
    torch = pytest.importorskip("torch")
    from dr_core.llm.constraints import grammar_processor

    if engine == "xgrammar":
        pytest.importorskip("xgrammar")
    eos = tok.eos_token_id
    proc = grammar_processor(constraint, tok, [eos], prompt_len=1, engine=engine)
    g = torch.Generator().manual_seed(seed)
    ids = torch.tensor([[eos]])
    for _ in range(max_steps):
        scores = proc(ids, torch.randn(1, len(tok), generator=g))
        nxt = int(torch.argmax(scores[0]))
        if nxt == eos:
            break
        ids = torch.cat([ids, torch.tensor([[nxt]])], dim=1)
    return tok.decode(ids[0, 1:].tolist())


ENGINES = ["masks", "xgrammar"]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("seed", range(5))
def test_random_logits_still_give_valid_actions(seed, engine):
    tok = _tok()
    c = ActionListConstraint(upper=UPPER, max_actions=3)
    text = _decode_randomly(c, tok, seed, engine=engine)
    assert 1 <= len(c.validate(text)) <= 3, text
    assert c.automaton().matches(text)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("seed", range(3))
def test_random_logits_still_give_valid_plans(seed, engine):
    tok = _tok()
    c = SkillPlanConstraint(objects=["red_block", "plate", "drawer-2"], max_steps=4)
    labels = c.validate(_decode_randomly(c, tok, seed, engine=engine))
    assert 1 <= len(labels) <= 4
    assert all(o in ("red_block", "plate", "drawer-2") for lab in labels for o in lab.objects)


def test_token_vocab_recovers_byte_level_text():
    from dr_core.llm.token_vocab import TokenVocab

    tok = _tok()
    idx = TokenVocab(tok)
    for text in ["[[12, 3", " Place[red_block, plate]"]:
        ids = tok(text, add_special_tokens=False)["input_ids"]
        assert "".join(idx.texts[i] for i in ids) == text
    assert tok.eos_token_id not in idx.texts  # special tokens never spell grammar text


@pytest.mark.parametrize("budget", [17, 23, 40])
def test_budget_aware_decoding_closes_the_list_in_time(budget):
    # With single-character steps the shortest valid reply is "[[0,0,0,0,0,0,0]]" (17 chars);
    # a budget at or above it always ends in a complete list, however the logits push (a
    # smaller one is refused: test_a_budget_below_the_shortest_reply_is_refused_with_the_numbers).
    torch = pytest.importorskip("torch")
    from dr_core.llm import GrammarLogitsProcessor

    tok = _tok()
    c = ActionListConstraint(upper=UPPER, max_actions=5)
    proc = GrammarLogitsProcessor(c, tok, [tok.eos_token_id], prompt_len=0, max_new_tokens=budget)
    g = torch.Generator().manual_seed(budget)
    ids = torch.zeros((1, 0), dtype=torch.long)
    for _ in range(budget):
        nxt = int(torch.argmax(proc(ids, torch.randn(1, len(tok), generator=g))[0]))
        if nxt == tok.eos_token_id:
            break
        ids = torch.cat([ids, torch.tensor([[nxt]])], dim=1)
    text = tok.decode(ids[0].tolist())
    assert c.validate(text), text
    assert ids.shape[1] <= budget


def test_a_budget_below_the_shortest_reply_is_refused_with_the_numbers():
    """The budget counts a token per character: a grammar whose shortest reply is longer than
    max_new_tokens would end the reply at once (an empty reply that says nothing of why)."""
    from dr_core.llm import GrammarLogitsProcessor

    tok = _tok()
    c = SkillActionConstraint(["Reach[red_block]", "Grasp[red_block]"], upper=UPPER)
    need = c.automaton().distance(c.automaton().start)
    with pytest.raises(LLMConfigError, match=f"at least {need:.0f}"):
        GrammarLogitsProcessor(c, tok, [tok.eos_token_id], prompt_len=0, max_new_tokens=int(need) - 1)
    GrammarLogitsProcessor(c, tok, [tok.eos_token_id], prompt_len=0, max_new_tokens=int(need))


def test_distance_to_acceptance():
    c = ActionListConstraint(upper=UPPER, max_actions=2)
    a = c.automaton()
    assert a.distance(a.start) == len("[[0,0,0,0,0,0,0]]")
    s = a.walk(a.start, "[[1,2,3,4,5,6,1")
    assert a.distance(s) == 2 and a.distance(a.walk(s, "]]")) == 0


def test_two_object_labels_name_two_different_objects():
    c = SkillPlanConstraint(objects=["cup", "plate", "tray"])
    assert c.automaton().matches("Place[cup, plate], Move[plate, tray], Move[cup]")
    assert not c.automaton().matches("Place[cup, cup]")
    with pytest.raises(ConstraintViolation, match="names 'cup' twice"):
        c.validate("Place[cup, cup]")
    many = SkillPlanConstraint(objects=[f"o{i}" for i in range(20)])  # too many for the pair table
    assert many.automaton().matches("Place[o1, o1]")  # the grammar allows it, validation does not
    with pytest.raises(ConstraintViolation, match="names 'o1' twice"):
        many.validate("Place[o1, o1]")


# -- the JSON-schema form and the compliance check -------------------------------------------------


def test_action_schema_accepts_exactly_the_valid_lists():
    jsonschema = pytest.importorskip("jsonschema")
    c = ActionListConstraint(max_actions=2, upper=ActionCodec.rlbench(voxels=50).upper)
    schema = c.json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    ok = [[[49, 0, 3, 71, 0, 36, 1]], [[0] * 7, [1, 2, 3, 4, 5, 6, 0]]]
    bad = [[], [[50, 0, 3, 71, 0, 36, 1]], [[1, 0, 3, 72, 0, 36, 1]], [[1, 0, 3, 7, 0, 36, 2]]]
    bad += [[[1, 2, 3, 4, 5, 6]], [[1, 2, 3, 4, 5, 6, 1, 1]], [[0] * 7] * 3, [[1.5, 0, 0, 0, 0, 0, 0]]]
    for v in ok:
        jsonschema.validate(v, schema)
        assert c.validate(json.dumps(v)) == tuple(map(tuple, v)) and c.complies(json.dumps(v, indent=2))
    for v in bad:
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(v, schema)
        assert not c.complies(json.dumps(v))


def test_plan_schema_holds_each_string_to_the_label_grammar():
    jsonschema = pytest.importorskip("jsonschema")
    c = SkillPlanConstraint(objects=["red_block", "plate"], max_steps=3)
    schema = c.json_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    good = ["Reach[red_block]", "Grasp[red_block]", "Place[red_block, plate]"]
    jsonschema.validate(good, schema)
    text = json.dumps(good)
    assert [str(x) for x in c.validate(text)] == good and c.complies(text)
    for bad in (["Place[red_block, red_block]"], ["Grasp[cup]"], ["Fly[plate]"], ["x Grasp[plate]"],
                ["Grasp[plate] x"], good + ["Release[red_block]"], []):  # fmt: skip
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)
        assert not c.complies(json.dumps(bad))
    with pytest.raises(ConstraintViolation, match="not in the scene"):
        c.validate('["Grasp[cup]"]')


def test_label_schema_and_its_json_reply():
    c = SkillLabelConstraint(objects=["cup", "plate"])
    assert c.json_schema()["pattern"].startswith("^(") and c.json_schema()["pattern"].endswith(")$")
    assert str(c.validate('"Grasp[cup]"')) == "Grasp[cup]" and c.complies('"Grasp[cup]"')
    assert not c.complies('"Grasp[bowl]"')


def test_complies_is_strict_where_validate_is_lenient():
    c = ActionListConstraint(upper=UPPER, max_actions=2)
    prose = "Sure! [[1, 2, 3, 4, 5, 6, 1]]"
    assert c.validate(prose) and not c.complies(prose)
    assert not c.complies("```json\n[[1, 2, 3, 4, 5, 6, 1]]\n```")
    assert c.complies("[[1,2,3,4,5,6,1]]") and c.complies("[ [1, 2, 3, 4, 5, 6, 1] ]\n")
    assert c.complies("[[1, 2, 3,", partial=True) and not c.complies("[[1, 2, 3,")
    assert not c.complies("Sure", partial=True)


def test_equal_constraints_share_one_automaton():
    a, b = ActionListConstraint(upper=UPPER, max_actions=3), ActionListConstraint(upper=UPPER, max_actions=3)
    assert (
        a.automaton() is b.automaton() and a.automaton() is not ActionListConstraint(upper=UPPER).automaton()
    )


# -- choosing the local engine ---------------------------------------------------------------------


def test_grammar_engine_choice(monkeypatch):
    from dr_core.llm.constraints import (
        GRAMMAR_ENGINE_ENV,
        GrammarLogitsProcessor,
        NumpyGrammarProcessor,
        grammar_engine,
        grammar_processor,
    )

    monkeypatch.delenv(GRAMMAR_ENGINE_ENV, raising=False)
    assert grammar_engine() == "masks"
    monkeypatch.setenv(GRAMMAR_ENGINE_ENV, "XGrammar")
    assert grammar_engine() == "xgrammar" and grammar_engine("masks") == "masks"
    monkeypatch.setenv(GRAMMAR_ENGINE_ENV, "outlines")
    with pytest.raises(LLMConfigError, match="valid: masks, xgrammar"):
        grammar_engine()
    tok, c = _tok(), ActionListConstraint(upper=UPPER)
    assert type(grammar_processor(c, tok, [tok.eos_token_id], 0, engine="masks")) is GrammarLogitsProcessor
    p = grammar_processor(c, tok, [tok.eos_token_id], 0, scores="numpy", engine="masks")
    assert type(p) is NumpyGrammarProcessor
    with pytest.raises(LLMConfigError, match="'torch' or 'numpy'"):
        grammar_processor(c, tok, [tok.eos_token_id], 0, scores="jax", engine="masks")


@pytest.mark.parametrize("engine", ENGINES)
def test_both_engines_allow_the_same_tokens(engine):
    # Along one valid reply, xgrammar's mask and the hand-written one allow the same tokens
    # (no budget: the hand-written masks only differ near the token limit).
    torch = pytest.importorskip("torch")
    pytest.importorskip("xgrammar")
    from dr_core.llm.constraints import grammar_processor

    tok = _tok()
    c = SkillPlanConstraint(objects=["red_block", "plate"], max_steps=3)
    reply = tok("Reach[red_block], Place[red_block, plate]", add_special_tokens=False)["input_ids"]
    procs = {e: grammar_processor(c, tok, [tok.eos_token_id], 0, engine=e) for e in ENGINES}
    for k in range(len(reply) + 1):
        ids = torch.tensor([reply[:k]], dtype=torch.long)
        allowed = {e: set(torch.nonzero(p(ids, torch.zeros(1, len(tok)))[0] == 0).flatten().tolist())
                   for e, p in procs.items()}  # fmt: skip
        assert allowed["masks"] == allowed["xgrammar"], k
        assert k == len(reply) or reply[k] in allowed[engine]
    assert tok.eos_token_id in allowed["xgrammar"]  # the plan is complete: it may end


@pytest.mark.parametrize("engine", ENGINES)
def test_both_engines_drive_llama_cpp(llama_embedded, engine):
    if engine == "xgrammar":
        pytest.importorskip("xgrammar")
    import llama_cpp

    from dr_core.llm.constraints import grammar_processor

    loaded = llama_embedded.loaded()
    llm = loaded.llm
    con = ActionListConstraint(upper=UPPER, max_actions=1)
    tokens = llm.tokenize(b"Robot actions for: pick up the cube at [30, 60, 3].\nActions: ", add_bos=True)
    with loaded.lock:
        llm.reset()
        proc = grammar_processor(con, loaded.vocab, [llm.token_eos()], len(tokens), 40, scores="numpy",
                                 engine=engine)  # fmt: skip
        out = llm.create_completion(tokens, max_tokens=40, temperature=0.0, top_k=0, min_p=0.0,
                                    logits_processor=llama_cpp.LogitsProcessorList([proc]))  # fmt: skip
        llm.reset()
    text = out["choices"][0]["text"]
    assert con.complies(text) and len(con.validate(text)) == 1, text


def test_the_transformers_backend_takes_the_engine_from_the_environment(tiny_llama_dir, monkeypatch):
    pytest.importorskip("xgrammar")
    from dr_core.llm import GenerationSettings, make_llm, system_user
    from dr_core.llm.constraints import GRAMMAR_ENGINE_ENV

    monkeypatch.setenv(GRAMMAR_ENGINE_ENV, "xgrammar")
    c = make_llm(f"transformers:{tiny_llama_dir}", device="cpu", prefix_cache=False)
    r = c.complete(system_user("sys", "act"), GenerationSettings(max_new_tokens=200, temperature=1.0, seed=3),
                   ActionListConstraint(upper=UPPER, max_actions=2))  # fmt: skip
    assert r.attempts == 1 and 1 <= len(r.value) <= 2
