"""The random baseline draws anew for every query (as X-ICM); every trace states the demos
really in the prompt, the codec's rotation rounding and the planner's reply."""

from __future__ import annotations

from dataclasses import replace

from dr_core.config import RetrievalConfig
from dr_core.llm import BaseClient, Completion
from dr_core.recompose.predictors import (
    FixedPlanner,
    ICLConfig,
    ICLPredictor,
    PredictorQuery,
    RetargetBaseline,
    SkillLibrary,
)
from dr_core.recompose.predictors.icl import ablation_config, query_draw_seed


class Actions(BaseClient):
    name, model = "scripted", "actions"

    def __init__(self):
        super().__init__()
        self.users = []

    def _generate(self, messages, settings, constraint):
        self.users.append(messages[-1].content)
        return Completion(text="[[50, 50, 40, 0, 36, 36, 1]]", model=self.model, backend=self.name)


def _ids(trace):
    return tuple(d["demo_id"] for d in trace.retrieval["demos"])


def _q(obs):
    return PredictorQuery(instruction="put the red block on the plate", observation=obs)


def test_bs_draws_new_demos_for_every_query_reproducibly(library, query_obs):
    small = replace(library, demos=list(library.demos))  # own retriever cache
    cfg = ablation_config("bs", ICLConfig(retrieval=RetrievalConfig(k_sim=2, k_cov=0)))
    a, b = ICLPredictor(small, Actions(), None, cfg), ICLPredictor(small, Actions(), None, cfg)
    draws_a = [_ids(a.predict(_q(query_obs)).trace) for _ in range(6)]
    draws_b = [_ids(b.predict(_q(query_obs)).trace) for _ in range(6)]
    assert draws_a == draws_b  # reproducible per (seed, query)
    assert len(set(draws_a)) > 1  # but not one draw for the whole episode
    assert query_draw_seed(42, 0) == 42 and query_draw_seed(42, 1) != query_draw_seed(43, 1)


def test_icl_trace_states_demos_in_prompt_and_rounding(library, query_obs):
    p = ICLPredictor(
        library,
        Actions(),
        FixedPlanner(["Reach[red_block]"]),
        ICLConfig(retrieval=RetrievalConfig(k_sim=2, k_cov=3)),
    )
    t = p.predict(_q(query_obs)).trace
    assert (
        t.demos_in_prompt == t.prompt["num_demos"] == sum(s["kind"] == "demo" for s in t.prompt["sections"])
    )
    assert t.to_dict()["rotation_rounding"] == "floor" and "demos in the prompt:" in t.summary()


def test_xicm_prompt_style_is_selectable_for_the_full_method(library, query_obs):
    llm = Actions()
    cfg = ICLConfig(prompt_style="xicm", retrieval=RetrievalConfig(k_sim=1, k_cov=0))
    ICLPredictor(library, llm, FixedPlanner(["Reach[red_block]"]), cfg).predict(_q(query_obs))
    assert llm.users[0].endswith(
        "['instruction': put the red block on the plate, "
        + "{"
        + "'plate': [30, 80, 20], 'red_block': [50, 40, 20]"
        + "}]>"
    )


def test_recomposer_trace_counts_its_demos_and_follows_round(library, query_obs):
    rnd = SkillLibrary(demos=library.demos, codec=library.codec.with_rounding("round"))
    r = RetargetBaseline(
        rnd, FixedPlanner(["Reach[red_block]", "Grasp[red_block]"]), RetrievalConfig(k_sim=2, k_cov=1)
    )
    t = r.predict(_q(query_obs)).trace
    assert t.rotation_rounding == "round" and t.demos_in_prompt == len(t.retrieval["demos"])
