"""The ICL predictor end to end with a scripted chat model (a 7B model cannot run here)."""

from __future__ import annotations

import pytest

from dr_core.llm.base import BaseClient, Completion
from dr_core.llm.exceptions import LLMConnectionError
from dr_core.recompose.predictors import (
    ABLATIONS,
    FixedPlanner,
    ICLConfig,
    ICLPredictor,
    PredictorError,
    PredictorQuery,
    ablation_config,
)

PLAN = ["Reach[red_block]", "Grasp[red_block]", "Move[red_block, plate]", "Release[red_block]"]


class ScriptedLLM(BaseClient):
    """Replies from a script, through the real validate-and-retry loop of BaseClient."""

    name = "scripted"
    model = "script"

    def __init__(self, replies, **kw):
        super().__init__(**kw)
        self.replies = list(replies)
        self.requests = []

    def _generate(self, messages, settings, constraint):
        self.requests.append(messages)
        self.settings = settings
        reply = self.replies.pop(0)
        if isinstance(reply, Exception):
            raise reply
        return Completion(
            text=reply, model=self.model, backend=self.name, prompt_tokens=100, completion_tokens=20
        )


def query(obs):
    return PredictorQuery(instruction="put the red block on the plate", observation=obs)


def test_full_method(library, query_obs):
    llm = ScriptedLLM(["[[60, 40, 30, 0, 36, 36, 1], [60, 40, 20, 0, 36, 36, 0]]"])
    p = ICLPredictor(library, llm, FixedPlanner(PLAN), ICLConfig())
    d = p.predict(query(query_obs))
    assert d.ok and d.actions == ((60, 40, 30, 0, 36, 36, 1), (60, 40, 20, 0, 36, 36, 0))
    t = d.trace
    assert t.plan == tuple(PLAN) and t.plan_source == "given"
    assert t.prompt["style"] == "skill_augmented"
    names = [s["name"] for s in t.prompt["sections"]]
    assert names[0] == "system" and names[-1] == "query" and len(names) == 2 + len(library.demos)
    assert t.retrieval["selection"] == "dual" and t.parse["ok"]
    assert set(t.timings_s) == {"plan", "retrieval", "prompt", "llm"}
    system, user = llm.requests[0]
    assert "skill-action pairs" in user.content and "plan: Reach[red_block]" in user.content


def test_retry_with_feedback_then_success(library, query_obs):
    llm = ScriptedLLM(["I would move the arm.", "[[1, 2, 3, 4, 5, 6, 1]]"])
    d = ICLPredictor(library, llm, FixedPlanner(PLAN)).predict(query(query_obs))
    assert d.ok and d.trace.llm["attempts"] == 2
    assert len(llm.requests[1]) == 4  # the rejected reply and the error were fed back


def test_parse_failure_is_reported_with_the_reply(library, query_obs):
    llm = ScriptedLLM(["no idea"] * 3)
    d = ICLPredictor(library, llm, FixedPlanner(PLAN)).predict(query(query_obs))
    assert not d.ok and d.failure == "parse_failure" and d.actions == ()
    assert d.trace.reply == "no idea" and d.trace.parse["issues"][0]["kind"] == "no_list"


def test_unconstrained_reply_keeps_valid_actions_and_reports_the_rest(library, query_obs):
    llm = ScriptedLLM(["[[1, 2, 3, 4, 5, 6, 1], [1, 2, 300, 4, 5, 6, 1]]"])
    d = ICLPredictor(library, llm, FixedPlanner(PLAN), ICLConfig(constrained=False)).predict(query(query_obs))
    assert d.actions == ((1, 2, 3, 4, 5, 6, 1),)
    assert [i["kind"] for i in d.trace.parse["issues"]] == ["out_of_range"]


def test_llm_errors_do_not_crash(library, query_obs):
    llm = ScriptedLLM([LLMConnectionError("connection refused at http://127.0.0.1:9")])
    d = ICLPredictor(library, llm, FixedPlanner(PLAN)).predict(query(query_obs))
    assert d.failure == "llm_error" and "connection refused" in d.trace.error


def test_ablations(library, query_obs):
    assert set(ABLATIONS) == {"bs", "ddl", "cdl", "sa-icl"}
    llm = ScriptedLLM(["[[1, 2, 3, 4, 5, 6, 1]]"] * 3)
    bs = ICLPredictor(library, llm, None, ablation_config("bs")).predict(query(query_obs))
    assert bs.trace.retrieval["selection"] == "random" and bs.trace.prompt["style"] == "xicm"
    assert "plan:" not in llm.requests[0][1].content
    ddl = ICLPredictor(library, llm, FixedPlanner(PLAN), ablation_config("ddl")).predict(query(query_obs))
    assert all(d["library"] == "dynamic" for d in ddl.trace.retrieval["demos"])
    cdl = ICLPredictor(library, llm, FixedPlanner(PLAN), ablation_config("cdl")).predict(query(query_obs))
    assert cdl.trace.prompt["style"] == "xicm" and cdl.trace.retrieval["selection"] == "dual"
    with pytest.raises(PredictorError, match="valid: bs, ddl, cdl, sa-icl"):
        ablation_config("everything")
    with pytest.raises(PredictorError, match="needs a planner"):
        ICLPredictor(library, llm, None, ablation_config("sa-icl"))


def test_relative_style_places_the_offsets_in_the_query_scene(library, query_obs):
    from dr_core.actions import ActionCodec

    lines = [
        "Reach[red_block]: [0, 0, 5, 0, 36, 36, 1]",
        "Grasp[red_block]: [0, 0, 0, 0, 36, 36, 0]",
        "Move[red_block, plate]: [1, -2, 8, 0, 36, 36, 0]",
        "Release[red_block]: [0, 0, -3, 0, 36, 36, 1]",
    ]
    llm = ScriptedLLM(["\n".join(lines)])
    p = ICLPredictor(library, llm, FixedPlanner(PLAN), ICLConfig(prompt_style="relative"))
    d = p.predict(query(query_obs))
    assert d.ok, d.trace.error
    codec = ActionCodec.rlbench()
    block = codec.voxelize([[0.2, -0.1, 0.8]])[0]
    plate = codec.voxelize([[0.0, 0.3, 0.8]])[0]
    assert d.actions[0][:3] == tuple(int(v) for v in block + [0, 0, 5])
    assert d.actions[1][:3] == tuple(int(v) for v in block)
    assert d.actions[2][:3] == tuple(int(v) for v in plate + [1, -2, 8])
    # The held block moves with the gripper: Release is relative to the Move.
    assert d.actions[3][:3] == (d.actions[2][0], d.actions[2][1], d.actions[2][2] - 3)
    assert d.trace.parse["actions"][2] == [1, -2, 8, 0, 36, 36, 0]  # the reply's own numbers
    assert d.trace.prompt["style"] == "relative"
    system, user = llm.requests[0]
    assert "relative to the skill's reference" in system.content
    assert user.content.rstrip().endswith("plan: " + ", ".join(PLAN))


def test_a_long_relative_plan_gets_the_token_budget_its_reply_needs(library, query_obs):
    """A 14-skill plan's reply spells 14 labels: the fixed 320 tokens cannot hold it (the
    budget-aware grammar then ended the reply at once, empty), so the budget grows with it."""
    from dr_core.llm.constraints import SkillActionConstraint

    plan = PLAN * 4
    lines = [f"{s}: [0, 0, 1, 0, 36, 36, {int(s.startswith(('Reach', 'Release')))}]" for s in plan]
    llm = ScriptedLLM(["\n".join(lines)])
    p = ICLPredictor(library, llm, FixedPlanner(plan), ICLConfig(prompt_style="relative"))
    d = p.predict(query(query_obs))
    assert d.ok, d.trace.error
    longest = "\n".join(f"{s}: [-99, -99, -99, 71, 71, 71, 1]" for s in plan)
    assert llm.settings.max_new_tokens >= len(longest) > 320
    # The budget covers what the grammar can need: its shortest reply fits with room to spare.
    a = SkillActionConstraint(plan, upper=p.codec.upper).automaton()
    assert a.distance(a.start) < llm.settings.max_new_tokens
    short = ScriptedLLM(["[[60, 40, 30, 0, 36, 36, 1]]"])
    ICLPredictor(library, short, FixedPlanner(PLAN), ICLConfig()).predict(query(query_obs))
    assert short.settings.max_new_tokens == ICLConfig().max_new_tokens  # absolute style: unchanged
