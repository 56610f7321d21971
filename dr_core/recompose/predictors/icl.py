"""The paper's predictor (Algorithm 1): plan -> dual-library retrieval -> skill-augmented prompt
-> LLM -> actions, with the ablation switches of the paper's component table (bs, ddl, cdl,
sa-icl: :data:`dr_core.retrieve.selection.ABLATIONS`, the table's one copy). The random
baseline draws anew for every query, seeded 42 + the evaluation seed as X-ICM's baseline.
"""

from __future__ import annotations

import time
from collections.abc import Collection
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from dr_core.config import RetrievalConfig
from dr_core.decompose.skills import SkillLabel
from dr_core.exceptions import DRError
from dr_core.recompose.predictors.base import (
    Decision,
    DecisionTrace,
    Planner,
    PredictorError,
    PredictorQuery,
    SkillLibrary,
    planner_details,
)
from dr_core.recompose.prompting import (
    Prompt,
    PromptExample,
    PromptQuery,
    build_prompt,
    parse_actions,
)
from dr_core.recompose.prompting.icl import check_prompt_style
from dr_core.recompose.prompting.observation import observation_text, scene_voxels
from dr_core.recompose.prompting.parser import ParseResult
from dr_core.recompose.prompting.relative import absolute_actions, longest_reply, parse_relative
from dr_core.retrieve import RetrievalResult
from dr_core.retrieve.selection import ABLATIONS, RANDOM_SEED, SELECTIONS

Selection = Literal["random", "dynamic", "dual"]


@dataclass(frozen=True, kw_only=True)
class ICLConfig:
    selection: Selection = "dual"
    skills: bool = True  # skill-augmented prompt (True) or the X-ICM prompt (False)
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    random_seed: int = RANDOM_SEED
    sampling_seed: int | None = 0  # the LLM sampler's seed (evaluation seed s samples with seed s)
    max_actions: int = 10
    constrained: bool = True  # force the reply into the action grammar
    # X-ICM uses 256, but SmolLM2 and Qwen2.5 spend a token per digit, so a reply of
    # max_actions=10 long actions takes up to ~290 tokens: the grammar's longest reply must fit.
    max_new_tokens: int = 320
    # X-ICM samples at temperature 0.1 with top_p 0.001, which keeps only the likeliest token:
    # greedy decoding, which is what 0 means here.
    temperature: float = 0.0
    # None: by the ablation (skills -> skill_augmented, else xicm, X-ICM's exact strings).
    prompt_style: str | None = None

    def __post_init__(self) -> None:
        if self.selection not in SELECTIONS:
            raise PredictorError(f"unknown demo selection {self.selection!r}; valid: {', '.join(SELECTIONS)}")
        if self.prompt_style is not None:
            check_prompt_style(self.prompt_style, PredictorError)
        if self.max_actions < 1:
            raise PredictorError(f"max_actions must be >= 1, got {self.max_actions}")

    @property
    def style(self) -> str:
        """The prompt style used: the configured one, or the ablation's."""
        return self.prompt_style or ("skill_augmented" if self.skills else "xicm")

    @property
    def num_demos(self) -> int:
        return self.retrieval.k_sim + self.retrieval.k_cov


def query_draw_seed(random_seed: int, query: int) -> int:
    """The seed of the random baseline's draw for the ``query``-th query of an episode: X-ICM
    seeds once (42) and draws anew per query; so does this, reproducibly per (seed, query)."""
    if query == 0:
        return int(random_seed)  # the first draw is the seed's own
    return int(np.random.default_rng([int(random_seed), int(query)]).integers(2**31 - 1))


def ablation_config(name: str, base: ICLConfig | None = None) -> ICLConfig:
    """The config of a named ablation (the table in :mod:`dr_core.retrieve.selection`),
    keeping ``base``'s other settings."""
    key = str(name).strip().lower()
    if key not in ABLATIONS:
        raise PredictorError(f"unknown ablation {name!r}; valid: {', '.join(ABLATIONS)}")
    a = ABLATIONS[key]
    return replace(base or ICLConfig(), selection=a.selection, skills=a.skills)


class ICLPredictor:
    """Skill-augmented in-context learning over a labelled seen-task library."""

    def __init__(
        self,
        library: SkillLibrary,
        llm: Any,
        planner: Planner | None = None,
        config: ICLConfig | None = None,
        name: str = "icl",
    ):
        self.library = library
        self.llm = llm
        self.planner = planner
        self.config = config or ICLConfig()
        self.name = name
        self.codec = library.codec
        self._queries = 0  # queries answered: the random baseline draws anew for each (X-ICM)
        if self.config.selection != "random" and planner is None:
            raise PredictorError(
                f"demo selection {self.config.selection!r} needs a planner (the plan drives retrieval)"
            )

    # -- the four phases (public, so the dashboard can run and override them one by one) -------
    def plan(self, query: PredictorQuery) -> tuple[list[SkillLabel], str]:
        """Phase 1: S_hat from the planner, and where it came from."""
        if self.planner is None:
            return [], "none"
        source = getattr(self.planner, "source", "planner")
        return list(self.planner.plan(query.instruction, query.observation)), source

    def select(
        self,
        plan: list[SkillLabel],
        query: PredictorQuery,
        *,
        exclude: Collection[str | int] = (),
        pin: Collection[str | int] = (),
    ) -> tuple[list[int], dict[str, Any], RetrievalResult]:
        """Phases 2-3: the demo indices in prompt order, their JSON record, and the full result."""
        cfg = self.config
        seed = query_draw_seed(cfg.random_seed, self._queries)
        result = self.library.select(
            plan,
            query.observation,
            cfg.retrieval,
            selection=cfg.selection,
            seed=seed,
            exclude=exclude,
            pin=pin,
        )
        record = {"selection": cfg.selection, **result.to_dict()}
        if cfg.selection == "random":
            record["seed"] = cfg.random_seed
            record["draw"] = {"query": self._queries, "seed": seed}
        return result.indices, record, result

    def make_prompt(self, chosen: list[int], plan: list[SkillLabel], query: PredictorQuery) -> Prompt:
        """Phase 4a: the skill-augmented (or X-ICM) prompt for the chosen demos."""
        style = self.config.style
        with_skills = style != "xicm"
        examples = [
            PromptExample.from_demo(self.library.demos[i], self.codec, require_skills=with_skills)
            for i in chosen
        ]
        obs = query.observation
        q = PromptQuery(
            instruction=query.instruction,
            observation=observation_text(obs.objects, self.codec, obs.gripper_open, obs.gripper_pose),
            plan=tuple(str(s) for s in plan),
            objects=scene_voxels(obs.objects, self.codec),
        )
        return build_prompt(examples, q, self.codec, style=style)

    def ask(self, prompt: Prompt) -> tuple[Any, ParseResult | None, str, float]:
        """Phase 4b: the LLM's completion (or None), the parse report, an error message and the
        latency. Never raises for a backend or format failure: those come back as the error."""
        from dr_core.llm.base import GenerationSettings, system_user

        cfg = self.config
        relative = prompt.style == "relative"
        constraint = None
        if cfg.constrained:
            from dr_core.llm.constraints import ActionListConstraint, SkillActionConstraint

            if relative:
                constraint = SkillActionConstraint(prompt.plan, upper=self.codec.upper)
            else:
                constraint = ActionListConstraint(max_actions=cfg.max_actions, upper=self.codec.upper)

        def parse(reply: str) -> ParseResult:
            if relative:
                return parse_relative(reply, prompt.plan, self.codec)
            return parse_actions(reply, self.codec, cfg.max_actions)

        budget = cfg.max_new_tokens
        if relative:
            # One line per plan skill, its label spelled out: a 14-skill plan needs ~600 tokens,
            # so the budget grows with the plan (a token is at least one character, plus EOS).
            budget = max(budget, len(longest_reply(prompt.plan, self.codec)) + 8)
        settings = GenerationSettings(
            max_new_tokens=budget, temperature=cfg.temperature, seed=cfg.sampling_seed
        )
        t = time.perf_counter()
        try:
            completion = self.llm.complete(system_user(prompt.system, prompt.user), settings, constraint)
        except DRError as e:
            attempts = getattr(e, "attempts", None) or []
            reply = attempts[-1][0] if attempts else ""
            return None, parse(reply) if reply else None, str(e) or type(e).__name__, time.perf_counter() - t
        return (
            completion,
            parse(completion.text),
            "",
            time.perf_counter() - t,
        )

    def place(self, prompt: Prompt, actions: tuple, query: PredictorQuery) -> tuple[tuple, tuple[str, ...]]:
        """Phase 4c: the reply's actions as the robot executes them, and a note per step that
        fell back or was clipped. A relative reply's positions are offsets from each plan
        skill's reference, placed in the query's scene; other replies are absolute already."""
        if prompt.style != "relative" or not actions:
            return tuple(actions), ()
        obs = query.observation
        scene = {n: o.position for n, o in obs.objects.items()}
        return absolute_actions(prompt.plan, actions, scene, obs.gripper_pose.position, self.codec)

    def predict(
        self,
        query: PredictorQuery,
        *,
        plan: list[SkillLabel] | None = None,
        exclude: Collection[str | int] = (),
        pin: Collection[str | int] = (),
    ) -> Decision:
        """The whole pipeline; ``plan`` replaces the planner's S_hat (a user's edit)."""
        timings: dict[str, float] = {}
        t = time.perf_counter()
        if plan is not None:
            plan_source = "given"
        else:
            try:
                plan, plan_source = self.plan(query)
            except DRError as e:
                return self._fail("plan_failure", f"planner failed: {e}", timings)
        timings["plan"] = time.perf_counter() - t

        t = time.perf_counter()
        chosen, retrieval, _ = self.select(plan, query, exclude=exclude, pin=pin)
        self._queries += 1
        timings["retrieval"] = time.perf_counter() - t

        t = time.perf_counter()
        prompt = self.make_prompt(chosen, plan, query)
        timings["prompt"] = time.perf_counter() - t

        completion, parsed, error, timings["llm"] = self.ask(prompt)
        actions, notes = self.place(
            prompt, parsed.actions if completion is not None and parsed else (), query
        )
        trace = DecisionTrace(
            predictor=self.name,
            plan=tuple(str(s) for s in plan),
            plan_source=plan_source,
            retrieval=retrieval,
            prompt=prompt.to_dict(),
            reply=completion.text if completion is not None else (parsed.reply if parsed else ""),
            parse=parsed.to_dict() if parsed else None,
            actions=actions,
            notes=notes,
            timings_s=timings,
            tokens={"prompt": completion.prompt_tokens or 0, "completion": completion.completion_tokens or 0}
            if completion is not None
            else {},
            llm=completion.to_dict() if completion is not None else None,
            error=error,
            demos_in_prompt=prompt.num_demos,
            planner=planner_details(self.planner) if plan_source != "given" else None,
            rotation_rounding=self.codec.rotation_rounding,
        )
        if completion is None:
            # Replies that never satisfied the grammar: a parse failure; no reply at all: the backend.
            kind = "parse_failure" if parsed is not None else "llm_error"
            return Decision(actions=(), trace=trace, failure=kind)
        return Decision(actions=trace.actions, trace=trace, failure="" if trace.actions else "parse_failure")

    def _fail(self, kind: str, message: str, timings: dict[str, float]) -> Decision:
        return Decision(
            actions=(),
            trace=DecisionTrace(predictor=self.name, timings_s=timings, error=message),
            failure=kind,
        )
