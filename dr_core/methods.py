"""Which method is this? One answer for the CLI, the dashboard and the evaluation.

A run's settings are one :class:`dr_core.run_config.RunConfig`. This module names the methods
a front end offers (:data:`METHODS`: the rows of the paper's component table in
:mod:`dr_core.retrieve.selection`, and the LLM-free retargeting baseline), puts a choice of one
into a run (:func:`choose`), and builds a run's planner and predictor with :func:`build`
(:func:`build_planner`, :func:`build_predictor`), the only factories, so the dashboard and
``dr eval`` cannot run different methods under one name.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from dr_core.config import RetrievalConfig
from dr_core.decompose.skills import SkillLabel
from dr_core.recompose.predictors import (
    ABLATIONS,
    FixedPlanner,
    ICLConfig,
    ICLPredictor,
    Planner,
    Predictor,
    PredictorError,
    RetargetBaseline,
    ablation_config,
)
from dr_core.retrieve.selection import RANDOM_SEED
from dr_core.run_config import PRESETS, PredictorConfig, RunConfig, RunConfigError
from dr_core.workspace import Workspace

RANDOM_SEED_BASE = RANDOM_SEED  # evaluation seed s draws the random baseline's demos with 42 + s

# The named methods, in the paper's table order, then the recomposer.
METHODS: dict[str, PredictorConfig] = {
    **{a: PredictorConfig(kind="icl", ablation=a) for a in ABLATIONS},
    "recompose": PredictorConfig(kind="recompose"),
}


def method_names(kind: str | None = None) -> list[str]:
    """The registry's names (of one predictor kind's methods when given): the front ends'
    choices."""
    return [n for n, p in METHODS.items() if kind is None or p.kind == kind]


def parse_method(text: str) -> PredictorConfig:
    """A registry name (``sa-icl``, ``bs``, ``recompose``, ...), ``icl/<ablation>``, ``icl``
    (the full method) or ``recompose/<ablation>`` (the recomposer on that demo selection)."""
    key = str(text or "").strip().lower()
    if key in METHODS:
        return METHODS[key]
    kind, _, abl = key.partition("/")
    if kind == "icl" and (abl or "sa-icl") in ABLATIONS:
        return METHODS[abl or "sa-icl"]
    if kind == "recompose" and abl in ABLATIONS:
        return PredictorConfig(kind="recompose", ablation=abl)
    raise RunConfigError(
        f"unknown method {text!r}; valid: {', '.join(METHODS)}, icl/<ablation> or recompose/<ablation> "
        f"(ablations: {', '.join(ABLATIONS)})"
    )


def choose(choice: str | PredictorConfig, run: RunConfig) -> RunConfig:
    """``run`` (a session's settings: the dashboard's Settings, the CLI's flags) with the
    predictor and ablation of a front end's choice; its LLM, encoder, planner, retrieval and
    rounding stay."""
    p = choice if isinstance(choice, PredictorConfig) else parse_method(choice)
    return run.override(predictor={"kind": p.kind, "ablation": p.ablation})


def llm_settings(
    backend: str,
    *,
    model: str | None = None,
    base_url: str | None = None,
    runtime: str = "auto",
    isolation: str = "none",
    record_path: str | None = None,
    record_mode: str = "auto",
) -> dict[str, Any]:
    """The LLM spec (fields of :class:`dr_core.llm.LLMSpec`) of a front end's LLM settings.

    ``isolation="auto"`` (the dashboard's) runs native runtimes in a worker process, so a crash
    there ends one request and not the server."""
    from dr_core.llm.registry import canonical_backend

    spec: dict[str, Any] = {"backend": canonical_backend(backend)}
    if isolation != "none":
        spec["isolation"] = isolation
    if spec["backend"] == "embedded":
        spec["runtime"] = runtime
    if model and model.strip():
        spec["model"] = model.strip()
    if base_url and base_url.strip():
        spec["base_url"] = base_url.strip()
    if record_path:
        spec["record_path"] = str(record_path)
        spec["record_mode"] = record_mode
    return spec


def build_planner(
    cfg: RunConfig,
    ws: Workspace,
    *,
    plan: Sequence[SkillLabel | str] | None = None,
    plan_source: str = "given",
    task: str | None = None,
    seed: int | None = None,
    variation: int | None = None,
) -> Planner:
    """A given plan (the user's edit; ``plan_source`` says where it came from), the oracle
    plan (the scripted expert's labels for this episode, variation included), or the planning
    agent on ``ws``'s LLM.

    The planning agent plans any task of any env: its objects come from each query's
    observation, its movable objects from the env's task registry, and its prompt's examples
    from the nearest seen demos of the library."""
    if plan is not None:
        return FixedPlanner(plan, source=plan_source)
    if cfg.planner == "expert":
        if task is None:
            raise PredictorError("the oracle (expert) plan needs the task (and seed) of the episode")
        return FixedPlanner(ws.expert_plan(task, seed, variation), source="expert")
    from dr_core.retrieve.planner import PlanningAgent

    return PlanningAgent(
        ws.planner_llm(),
        codec=ws.codec,
        movable_objects=ws.movable_objects(task),
        examples=ws.plan_examples(),
        grasp_rule=ws.grasp_rule(task),
    )


def build(
    cfg: RunConfig,
    view: Workspace,
    *,
    task: str | None = None,
    episode_seed: int | None = None,
    variation: int | None = None,
    plan: Sequence[SkillLabel | str] | None = None,
    plan_source: str = "given",
    eval_seed: int = 0,
) -> tuple[Planner, Predictor]:
    """The planner and the predictor of ``cfg`` for one episode, on ``view`` (``cache.derive(cfg)``,
    or a view derived from that one, e.g. with a recording LLM): what the dashboard,
    ``dr rollout`` and ``dr eval`` run.

    ``task``, ``episode_seed`` and ``variation`` name the episode (the oracle plan is its
    expert's); ``plan`` is a given plan (from ``plan_source``); ``eval_seed`` is the evaluation
    seed (see :func:`build_predictor`)."""
    planner = build_planner(
        cfg, view, plan=plan, plan_source=plan_source, task=task, seed=episode_seed, variation=variation
    )
    return planner, build_predictor(cfg, view, planner, seed=eval_seed)


# What the embedded preset changes where a run on the embedded model keeps the paper's numbers.
_EMBEDDED = PRESETS["embedded"].predictor
EMBEDDED_PROFILE = {
    "prompt_style": _EMBEDDED.prompt_style,
    "k_sim": _EMBEDDED.retrieval.k_sim,
    "k_cov": _EMBEDDED.retrieval.k_cov,
}


def embedded_profile(cfg: RunConfig) -> tuple[str | None, RetrievalConfig]:
    """The prompt style and retrieval ``cfg`` runs with: the embedded preset's
    (:data:`dr_core.run_config.PRESETS`) where it applies (the ICL predictor on the embedded
    model, with the paper's k_sim and k_cov), else its own. A run that names a prompt style
    keeps it; one with other k_sim / k_cov keeps those."""
    from dr_core.llm.registry import canonical_backend

    p = cfg.predictor
    style, retrieval = p.prompt_style, p.retrieval
    if p.kind != "icl" or canonical_backend(str(cfg.llm.get("backend", "embedded"))) != "embedded":
        return style, retrieval
    paper = RetrievalConfig()
    if (retrieval.k_sim, retrieval.k_cov) == (paper.k_sim, paper.k_cov):
        retrieval = replace(retrieval, k_sim=_EMBEDDED.retrieval.k_sim, k_cov=_EMBEDDED.retrieval.k_cov)
    if style is None and ABLATIONS[p.ablation].skills:
        # The arms without skills (bs, ddl, cdl) keep X-ICM's prompt: no skill to be relative to.
        style = _EMBEDDED.prompt_style
    return style, retrieval


def build_predictor(cfg: RunConfig, ws: Workspace, planner: Planner | None, *, seed: int = 0) -> Predictor:
    """The predictor of ``cfg`` for evaluation seed ``seed``.

    ``ws`` is ``cache.derive(cfg)`` (or a view derived from that one, e.g. with a recording
    LLM): its library, encoder features and LLM are the run's. A seed changes what is random in
    a method: the baseline's demo draw and the LLM's sampling, as in AGNOSTOS's three seeds."""
    library = ws.skill_library()
    random_seed = RANDOM_SEED_BASE + seed
    p = cfg.predictor
    if p.kind == "icl":
        style, retrieval = embedded_profile(cfg)
        base = ICLConfig(retrieval=retrieval, random_seed=random_seed, sampling_seed=seed, prompt_style=style)
        icl = ablation_config(p.ablation, base)
        # The random baseline (X-ICM's) has no planner: its demos and prompt ignore a plan.
        used = None if icl.selection == "random" else planner
        return ICLPredictor(library, ws.llm(), used, icl, name=f"icl/{p.ablation}")
    if planner is None:
        raise PredictorError("the recomposer needs a planner: it recomposes the planned skills")
    return RetargetBaseline(
        library, planner, p.retrieval, name=cfg.name, selection=p.selection, random_seed=random_seed
    )
