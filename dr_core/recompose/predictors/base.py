"""The predictor interface: an observation in, a few discrete actions and a full trace out.

Every predictor (the paper's ICL predictor and its ablations, the LLM-free recomposer) returns
a :class:`Decision` whose :class:`DecisionTrace` holds everything needed to debug it: the plan,
the retrieval with every score, the prompt, the raw reply, the parse report, the actions,
timings and token counts.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from dr_core.actions import ActionCodec
from dr_core.config import RetrievalConfig
from dr_core.data.records import Demo, DiscreteAction
from dr_core.decompose.skills import SkillLabel
from dr_core.exceptions import DRError
from dr_core.retrieve import DualLibraryRetriever, RetrievalResult
from dr_core.retrieve.selection import RANDOM_SEED, select_demos

if TYPE_CHECKING:
    from dr_core.envs.base import Observation, TaskInfo


class PredictorError(DRError, ValueError):
    """A predictor is misconfigured (unknown name, missing backend, empty library)."""


@dataclass(frozen=True, kw_only=True)
class PredictorQuery:
    """What a predictor decides from: the instruction and the current observation."""

    instruction: str
    observation: Observation
    task: TaskInfo | None = None
    step: int = 0  # env steps taken so far in this episode
    executed: tuple[DiscreteAction, ...] = ()  # actions executed so far

    @property
    def object_names(self) -> tuple[str, ...]:
        return tuple(sorted(self.observation.objects))


# How a trace, a report or the dashboard names where a plan came from. The expert's plan is
# the scripted expert's own labels for the test episode: an oracle no real planner has.
PLAN_SOURCE_LABELS = {
    "expert": "oracle plan",
    "planner": "LLM planner",
    "given": "given plan",
    "none": "no plan",
}


def plan_source_label(source: str) -> str:
    """``oracle plan`` for the expert's labels, ``LLM planner`` for the planning agent."""
    return PLAN_SOURCE_LABELS.get(source, source or "unknown")


def planner_details(planner: Any) -> dict[str, Any] | None:
    """What the trace keeps of the planner's latest plan (the planning agent's reply, its
    library examples and clauses), or None for a fixed plan."""
    last = getattr(planner, "last_plan", None)
    return last.summary() if last is not None and hasattr(last, "summary") else None


@dataclass(frozen=True, kw_only=True)
class DecisionTrace:
    """Everything a decision was made from, JSON-ready through :meth:`to_dict`."""

    predictor: str
    plan: tuple[str, ...] = ()
    plan_source: str = ""  # "planner", "given", "expert", ...
    retrieval: dict[str, Any] | None = None
    prompt: dict[str, Any] | None = None
    reply: str = ""
    parse: dict[str, Any] | None = None
    actions: tuple[DiscreteAction, ...] = ()
    skills: tuple[str, ...] = ()  # the skill each action is meant to perform, where known
    timings_s: dict[str, float] = field(default_factory=dict)
    tokens: dict[str, int] = field(default_factory=dict)
    llm: dict[str, Any] | None = None
    notes: tuple[str, ...] = ()
    error: str = ""
    demos_in_prompt: int | None = None  # demos really shown (ICL) or recomposed from
    planner: dict[str, Any] | None = None  # the planning agent's reply, examples, clauses
    rotation_rounding: str = ""  # the codec's rotation binning: floor (paper) or round (X-ICM)

    def to_dict(self) -> dict[str, Any]:
        return {
            "demos_in_prompt": self.demos_in_prompt,
            "planner": self.planner,
            "rotation_rounding": self.rotation_rounding,
            "predictor": self.predictor,
            "plan": list(self.plan),
            "plan_source": self.plan_source,
            "retrieval": self.retrieval,
            "prompt": self.prompt,
            "reply": self.reply,
            "parse": self.parse,
            "actions": [list(a) for a in self.actions],
            "skills": list(self.skills),
            "timings_s": dict(self.timings_s),
            "tokens": dict(self.tokens),
            "llm": self.llm,
            "notes": list(self.notes),
            "error": self.error,
        }

    def summary(self) -> str:
        t = ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in self.timings_s.items())
        lines = [
            f"predictor: {self.predictor}",
            f"plan ({plan_source_label(self.plan_source)}): {', '.join(self.plan) or '(none)'}",
        ]
        if self.demos_in_prompt is not None:
            lines.append(f"demos in the prompt: {self.demos_in_prompt}")
        if self.rotation_rounding:
            lines.append(f"rotation rounding: {self.rotation_rounding}")
        if self.retrieval:
            demos = self.retrieval.get("demos", [])
            n_cov = sum(d["library"] == "coverage" for d in demos)
            lines.append(
                f"retrieval: {len(demos) - n_cov} dynamic + {n_cov} coverage demos, "
                f"gap after: {', '.join(self.retrieval.get('gap_after', [])) or '(none)'}"
            )
        if self.tokens:
            lines.append(f"prompt tokens: {self.tokens.get('total', '?')}")
        lines.append(f"actions: {len(self.actions)}" + (f" ({self.error})" if self.error else ""))
        for a, s in zip(self.actions, self.skills or [""] * len(self.actions), strict=False):
            lines.append(f"  {list(a)}  {s}")
        lines.append(f"timings: {t}")
        return "\n".join(lines)


@dataclass(frozen=True, kw_only=True)
class Decision:
    actions: tuple[DiscreteAction, ...]
    trace: DecisionTrace
    failure: str = ""  # "" or why no usable action came out: parse_failure, llm_error, ...

    @property
    def ok(self) -> bool:
        return bool(self.actions) and not self.failure


@runtime_checkable
class Predictor(Protocol):
    name: str
    codec: ActionCodec

    def predict(self, query: PredictorQuery) -> Decision: ...


@runtime_checkable
class Planner(Protocol):
    """The planning agent pi_plan: instruction + scene state -> predicted skills S_hat."""

    def plan(self, instruction: str, observation: Observation) -> Sequence[SkillLabel]: ...


# The camera whose RGB image the visual encoder reads for a query (the demos' features are of
# the same camera's first frame).
QUERY_CAMERA = "front"


@dataclass(kw_only=True)
class SkillLibrary:
    """The seen-task library as predictors use it: demos, their global features, the codec.

    ``features`` are phi_vis of each demo's first front image (row i <-> demos[i]); None means
    retrieval by plan similarity alone.
    """

    demos: list[Demo]
    codec: ActionCodec
    features: np.ndarray | None = None
    encoder: Any = None  # a dr_core.perception VisualEncoder, to encode query images
    camera: str = QUERY_CAMERA
    # Token index + IDF weights per retrieval config: built once, shared by every predictor.
    _retrievers: dict[Any, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not self.demos:
            raise PredictorError("the skill library has no demos; build one with `dr build-library`")
        if self.features is not None and len(self.features) != len(self.demos):
            raise PredictorError(
                f"{len(self.features)} feature rows for {len(self.demos)} demos; recompute the features"
            )

    def retriever(self, config: RetrievalConfig) -> DualLibraryRetriever:
        """The dual-library retriever of these demos under ``config`` (cached)."""
        if config not in self._retrievers:
            self._retrievers[config] = DualLibraryRetriever.from_demos(self.demos, self.features, config)
        return self._retrievers[config]

    def select(
        self,
        plan: Sequence[SkillLabel | str],
        observation: Observation,
        config: RetrievalConfig,
        *,
        selection: str = "dual",
        seed: int = RANDOM_SEED,
        exclude: Collection[str | int] = (),
        pin: Collection[str | int] = (),
    ) -> RetrievalResult:
        """The demos for a plan and a query observation, by one of the component ablations'
        selections (see :mod:`dr_core.retrieve.selection`)."""
        return select_demos(
            self.retriever(config),
            plan,
            self.query_feature(observation),
            selection=selection,
            k_sim=config.k_sim,
            k_cov=config.k_cov,
            seed=seed,
            exclude=exclude,
            pin=pin,
        )

    def query_feature(self, observation: Observation) -> np.ndarray | None:
        """phi_vis of the query's image, when both an encoder and library features exist."""
        if self.encoder is None or self.features is None:
            return None
        return np.asarray(self.encoder.encode([observation.rgb(self.camera)]))[0]


class FixedPlanner:
    """A planner that returns a given plan: a user-edited S_hat, or the task's expert skills."""

    def __init__(self, plan: Sequence[SkillLabel | str], source: str = "given"):
        from dr_core.decompose.skills import as_label

        self.skills = tuple(as_label(s) for s in plan)
        self.source = source

    def plan(self, instruction: str, observation: Observation) -> Sequence[SkillLabel]:
        return self.skills
