"""Which method is this? One answer for the CLI, the dashboard and the evaluation.

A :class:`Method` names everything that makes a predictor: the predictor (the paper's ICL
predictor or the LLM-free recomposer), its ablation (a row of the component table in
:mod:`dr_core.retrieve.selection`), the planner, the LLM, the visual encoder, retrieval
overrides, the prompt style and the rotation rounding. Every front end parses its choices into
one (:func:`parse_method`, the registry :data:`METHODS`), derives a workspace view with its
settings (:func:`method_view`) and builds its planner and predictor with :func:`build_planner`
and :func:`build_predictor`, the only factories, so the dashboard and ``dr eval`` cannot run
different methods under one name.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

from dr_core.actions import ROTATION_ROUNDINGS
from dr_core.config import DRConfig, RetrievalConfig
from dr_core.decompose.skills import SkillLabel
from dr_core.exceptions import ConfigError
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
from dr_core.recompose.prompting import PROMPT_STYLES
from dr_core.retrieve.selection import RANDOM_SEED
from dr_core.workspace import PLANNERS, BackendConfig, Workspace

PREDICTORS = ("icl", "recompose")
RANDOM_SEED_BASE = RANDOM_SEED  # evaluation seed s draws the random baseline's demos with 42 + s
_RETRIEVAL_KEYS = tuple(f.name for f in fields(RetrievalConfig))


class MethodError(ConfigError):
    """A method is misspelt: an unknown name, predictor, ablation, planner or setting."""


def _choice(what: str, value: Any, valid: Sequence[str]) -> None:
    if value not in valid:
        raise MethodError(f"unknown {what} {value!r}; valid: {', '.join(valid)}")


@dataclass(frozen=True, kw_only=True)
class Method:
    """A predictor with all of its settings. ``retrieval`` overrides fields of the run's
    :class:`RetrievalConfig`; ``rotation_rounding`` None keeps the config's; ``prompt_style``
    None takes the ablation's (skill_augmented for sa-icl, xicm otherwise); ``value`` is the
    grid value a method stands for (the x of an ablation curve)."""

    name: str = ""  # "" : the registry's spelling (sa-icl, ..., recompose, recompose/bs)
    predictor: str = "icl"
    ablation: str = "sa-icl"
    planner: str = "llm"  # "llm": the planning agent; "expert": the oracle plan
    llm: Mapping[str, Any] = field(default_factory=lambda: {"backend": "embedded"})
    encoder: str = "efficientnet-lite0"  # or "none": retrieve by plan similarity alone
    retrieval: Mapping[str, Any] = field(default_factory=dict)
    prompt_style: str | None = None
    rotation_rounding: str | None = None
    value: str = ""

    def __post_init__(self) -> None:
        _choice("predictor", self.predictor, PREDICTORS)
        object.__setattr__(self, "ablation", str(self.ablation).strip().lower())
        _choice("ablation", self.ablation, tuple(ABLATIONS))
        _choice("planner", self.planner, PLANNERS)
        if self.prompt_style is not None:
            _choice("prompt style", self.prompt_style, PROMPT_STYLES)
        if self.rotation_rounding is not None:
            _choice("rotation rounding", self.rotation_rounding, ROTATION_ROUNDINGS)
        if not isinstance(self.encoder, str) or not self.encoder:
            raise MethodError(f"encoder must be a name (e.g. efficientnet-lite0, none), got {self.encoder!r}")
        unknown = sorted(set(self.retrieval) - set(_RETRIEVAL_KEYS))
        if unknown:
            raise MethodError(f"unknown retrieval settings {unknown}; valid: {', '.join(_RETRIEVAL_KEYS)}")
        RetrievalConfig(**dict(self.retrieval))  # validates the values
        from dr_core.llm import LLMSpec

        LLMSpec.from_dict(self.llm)  # validates the backend and its fields
        object.__setattr__(self, "llm", dict(self.llm))
        object.__setattr__(self, "retrieval", dict(self.retrieval))
        if not self.name:
            default = self.ablation if self.predictor == "icl" else "recompose"
            if self.predictor == "recompose" and self.ablation != "sa-icl":
                default = f"recompose/{self.ablation}"
            object.__setattr__(self, "name", default)

    @property
    def oracle(self) -> bool:
        """Planned by the oracle (the expert's labels), which no real planner has."""
        return self.planner == "expert"

    @property
    def uses_llm_for_actions(self) -> bool:
        return self.predictor == "icl"

    @property
    def selection(self) -> str:
        return ABLATIONS[self.ablation].selection

    @property
    def description(self) -> str:
        if self.predictor == "recompose":
            return f"LLM-free recomposer (demo selection as {ABLATIONS[self.ablation].paper_name})"
        a = ABLATIONS[self.ablation]
        return f"{a.paper_name}: {a.description}"

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        return {**d, "llm": dict(self.llm), "retrieval": dict(self.retrieval)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Method:
        if not isinstance(d, Mapping):
            raise MethodError(f"a method is a mapping of settings, got {type(d).__name__}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise MethodError(f"unknown method settings {unknown}; valid: {', '.join(known)}")
        try:
            return cls(**dict(d))
        except TypeError as e:  # a wrongly typed value the checks above did not name
            raise MethodError(f"bad method settings: {e}") from None

    def retrieval_config(self, base: RetrievalConfig) -> RetrievalConfig:
        return replace(base, **self.retrieval) if self.retrieval else base

    def dr_config(self, base: DRConfig) -> DRConfig:
        """``base`` with this method's retrieval overrides and rotation rounding."""
        overrides: dict[str, dict[str, Any]] = {}
        if self.retrieval:
            overrides["retrieval"] = dict(self.retrieval)
        if self.rotation_rounding is not None:
            overrides["codec"] = {"rotation_rounding": self.rotation_rounding}
        return base.with_overrides(overrides) if overrides else base

    def backends(self) -> BackendConfig:
        return BackendConfig(llm=self.llm, encoder=self.encoder, planner=self.planner)


# The named methods, in the paper's table order, then the recomposer.
METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        *(Method(predictor="icl", ablation=a) for a in ABLATIONS),
        Method(predictor="recompose"),
    )
}


def method_names(predictor: str | None = None) -> list[str]:
    """The registry's names (of one predictor's methods when given): the front ends' choices."""
    return [n for n, m in METHODS.items() if predictor is None or m.predictor == predictor]


def parse_method(text: str) -> Method:
    """A registry name (``sa-icl``, ``bs``, ``recompose``, ...), ``icl/<ablation>``, ``icl``
    (the full method) or ``recompose/<ablation>`` (the recomposer on that demo selection)."""
    key = str(text or "").strip().lower()
    if key in METHODS:
        return METHODS[key]
    kind, _, abl = key.partition("/")
    if kind == "icl" and (abl or "sa-icl") in ABLATIONS:
        return METHODS[abl or "sa-icl"]
    if kind == "recompose" and abl in ABLATIONS:
        return Method(predictor="recompose", ablation=abl)
    raise MethodError(
        f"unknown method {text!r}; valid: {', '.join(METHODS)}, icl/<ablation> or recompose/<ablation> "
        f"(ablations: {', '.join(ABLATIONS)})"
    )


def session_method(choice: str | Method, ws: Workspace) -> Method:
    """A front end's choice with the settings of the workspace view ``ws`` (the dashboard's
    Settings tab, the CLI's flags): its LLM, encoder, planner, retrieval and rounding."""
    m = choice if isinstance(choice, Method) else parse_method(choice)
    r = ws.config.retrieval
    return replace(
        m,
        llm=dict(ws.backends.llm),
        encoder=ws.backends.encoder,
        planner=ws.backends.planner,
        retrieval={k: getattr(r, k) for k in _RETRIEVAL_KEYS},
        rotation_rounding=ws.config.codec.rotation_rounding,
    )


def method_view(method: Method, ws: Workspace) -> Workspace:
    """A view of ``ws`` (sharing its caches) with ``method``'s config and backends."""
    return ws.derive(config=method.dr_config(ws.config), backends=method.backends())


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
    method: Method,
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
    if method.planner == "expert":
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
    method: Method,
    view: Workspace,
    *,
    task: str | None = None,
    episode_seed: int | None = None,
    variation: int | None = None,
    plan: Sequence[SkillLabel | str] | None = None,
    plan_source: str = "given",
    eval_seed: int = 0,
) -> tuple[Planner, Predictor]:
    """The planner and the predictor of ``method`` for one episode, on ``view`` (the method's
    :func:`method_view`): what the dashboard, ``dr rollout`` and ``dr eval`` run.

    ``task``, ``episode_seed`` and ``variation`` name the episode (the oracle plan is its
    expert's); ``plan`` is a given plan (from ``plan_source``); ``eval_seed`` is the evaluation seed (see
    :func:`build_predictor`)."""
    planner = build_planner(
        method, view, plan=plan, plan_source=plan_source, task=task, seed=episode_seed, variation=variation
    )
    return planner, build_predictor(method, view, planner, seed=eval_seed)


# The embedded SmolLM2 (135M, CPU) reads a compact prompt: the relative style (positions as
# offsets from each skill's object, recompose/prompting/relative.py), which its adapters are trained on
# (dr train-embedded); and 3 + 1 demos rather than the paper's 17 + 3, whose prompt is about
# five times longer than a 135M model can use on a CPU. A method that names a prompt
# style keeps it; one with other k_sim / k_cov keeps those.
EMBEDDED_PROFILE = {"prompt_style": "relative", "k_sim": 3, "k_cov": 1}


def embedded_profile(method: Method, retrieval: RetrievalConfig) -> tuple[str | None, RetrievalConfig]:
    """The prompt style and retrieval ``method`` runs with: :data:`EMBEDDED_PROFILE` where it
    applies (the ICL predictor on the embedded model), else its own."""
    from dr_core.llm.registry import canonical_backend

    style = method.prompt_style
    if (
        method.predictor != "icl"
        or canonical_backend(str(method.llm.get("backend", "embedded"))) != "embedded"
    ):
        return style, retrieval
    p, paper = EMBEDDED_PROFILE, RetrievalConfig()
    if (retrieval.k_sim, retrieval.k_cov) == (paper.k_sim, paper.k_cov):
        retrieval = replace(retrieval, k_sim=p["k_sim"], k_cov=p["k_cov"])
    if style is None and ABLATIONS[method.ablation].skills:
        # The arms without skills (bs, ddl, cdl) keep X-ICM's prompt: no skill to be relative to.
        style = p["prompt_style"]
    return style, retrieval


def build_predictor(method: Method, ws: Workspace, planner: Planner | None, *, seed: int = 0) -> Predictor:
    """The predictor of ``method`` for evaluation seed ``seed``.

    ``ws`` is :func:`method_view` of the method (or a view derived from that one, e.g. with a
    recording LLM): its library, encoder features and LLM are the method's. A seed changes what
    is random in a method: the baseline's demo draw and the LLM's sampling, as in AGNOSTOS's
    three seeds."""
    library = ws.skill_library()
    retrieval = method.retrieval_config(ws.config.retrieval)
    random_seed = RANDOM_SEED_BASE + seed
    if method.predictor == "icl":
        style, retrieval = embedded_profile(method, retrieval)
        base = ICLConfig(retrieval=retrieval, random_seed=random_seed, sampling_seed=seed, prompt_style=style)
        cfg = ablation_config(method.ablation, base)
        # The random baseline (X-ICM's) has no planner: its demos and prompt ignore a plan.
        used = None if cfg.selection == "random" else planner
        return ICLPredictor(library, ws.llm(), used, cfg, name=f"icl/{method.ablation}")
    if planner is None:
        raise PredictorError("the recomposer needs a planner: it recomposes the planned skills")
    return RetargetBaseline(
        library, planner, retrieval, name=method.name, selection=method.selection, random_seed=random_seed
    )
