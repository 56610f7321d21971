"""MetaICL-style training episodes for in-context recomposition, from seen tasks only.

Each episode is a prompt built exactly as the ICL predictor builds one at inference
(:func:`~dr_core.recompose.prompting.build_prompt` over demos chosen by the dual-library retriever), with a
seen-task demo as the query and the expert's discrete actions as the target. The query's own
task is never among its demos (leave-one-task-out), so the model is trained to recompose
skills from *other* tasks, as it must on an unseen one. Unseen tasks never appear: a library
holding their demos is refused, not filtered, since such a library should not be trained on.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from dr_core.actions import ActionCodec
from dr_core.config import RetrievalConfig
from dr_core.exceptions import DRError
from dr_core.recompose.prompting.icl import PromptExample, PromptQuery, build_prompt, check_prompt_style
from dr_core.recompose.prompting.observation import keyframe_observation_text, scene_voxels
from dr_core.recompose.prompting.relative import demo_steps, step_line
from dr_core.retrieve import DualLibraryRetriever
from dr_core.run_config import PRESETS


class RecipeError(DRError, ValueError):
    """A training recipe that cannot be built, or one that would leak unseen tasks."""


# The embedded model is trained on the prompt it reads at inference: the embedded preset's.
_EMBEDDED = PRESETS["embedded"].predictor


@dataclass(frozen=True, kw_only=True)
class TrainingRecipe:
    """What a training run is made of (recorded beside the weights, so a run can be redone)."""

    k_sim: int = _EMBEDDED.retrieval.k_sim
    k_cov: int = _EMBEDDED.retrieval.k_cov
    style: str = _EMBEDDED.prompt_style or "relative"
    seed: int = 0
    validation_tasks: tuple[str, ...] = ()  # seen tasks held out for model selection
    retrieval: dict[str, Any] = field(default_factory=dict)  # other RetrievalConfig fields

    def __post_init__(self) -> None:
        check_prompt_style(self.style, RecipeError)
        if self.k_sim < 1 or self.k_cov < 0:
            raise RecipeError(f"need k_sim >= 1 and k_cov >= 0, got k_sim={self.k_sim} k_cov={self.k_cov}")
        valid = set(RetrievalConfig.__dataclass_fields__) - {"k_sim", "k_cov"}
        bad = sorted(set(self.retrieval) - valid)
        if bad:
            raise RecipeError(f"unknown retrieval setting(s) {bad}; valid: {', '.join(sorted(valid))}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["validation_tasks"] = list(self.validation_tasks)
        return d


@dataclass(frozen=True, kw_only=True)
class TrainingEpisode:
    """One prompt and its target reply."""

    query_task: str
    query_demo: str
    demo_ids: tuple[str, ...]
    demo_tasks: tuple[str, ...]
    system: str
    user: str
    target: str  # the expert's discrete actions, as the model must write them
    split: str  # "train" or "validation"


def target_reply(demo: Any, codec: ActionCodec, style: str) -> str:
    """The expert's discrete actions as the model must write them in ``style``'s reply."""
    if style == "relative":
        return "\n".join(step_line(s.skill, s.action) for s in demo_steps(demo, codec))
    actions = PromptExample.from_demo(demo, codec, require_skills=False).actions
    return "[" + ", ".join("[" + ", ".join(str(int(v)) for v in a) + "]" for a in actions) + "]"


def _unseen_tasks() -> frozenset[str]:
    """Unseen in our registry or in AGNOSTOS (an imported RLBench library uses its names)."""
    from dr_core.envs import task_names
    from dr_core.envs.agnostos import agnostos_tasks

    return frozenset(task_names("unseen")) | frozenset(agnostos_tasks("unseen"))


def leave_one_task_out(demos: Sequence[Any]) -> list[Any]:
    """The demos a recipe may use: all of them, once checked to be seen tasks only.

    Raises :class:`RecipeError` naming the unseen tasks found (their demos must not reach
    training or model selection)."""
    unseen = sorted({d.task for d in demos} & _unseen_tasks())
    if unseen:
        raise RecipeError(
            f"the library holds demos of unseen task(s) {', '.join(unseen)}; train only on a library "
            "of seen tasks (the shipped one is)"
        )
    return list(demos)


def training_episodes(
    demos: Sequence[Any], recipe: TrainingRecipe, codec: ActionCodec
) -> Iterator[TrainingEpisode]:
    """Every labelled demo as a query, its prompt drawn from the other tasks' demos.

    The query's S_hat is its own cleaned labels (the plan a perfect planner would give); the
    retriever then runs as at inference, with the query task's demos excluded."""
    # ``codec``: the library's own (its workspace bounds), as the predictor encodes with; another
    # grid clips positions into the wrong box and the targets lose their heights.
    usable = [d for d in leave_one_task_out(demos) if d.skills and all(s is not None for s in d.skills)]
    if len({d.task for d in usable}) < 2:
        raise RecipeError("leave-one-task-out needs labelled demos of at least 2 seen tasks")
    unknown = sorted(set(recipe.validation_tasks) - {d.task for d in usable})
    if unknown:
        raise RecipeError(f"validation task(s) {unknown} have no labelled demos in this library")
    config = RetrievalConfig(**{**recipe.retrieval, "k_sim": recipe.k_sim, "k_cov": recipe.k_cov})
    retriever = DualLibraryRetriever.from_demos(usable, None, config)
    by_task: dict[str, list[str]] = {}
    for d in usable:
        by_task.setdefault(d.task, []).append(d.id)
    order = np.random.default_rng(recipe.seed).permutation(len(usable))
    with_skills = recipe.style != "xicm"
    # Validation tasks never reach a prompt either (as demos), only their own queries do: the
    # leave-one-task-out curve measures tasks the model has never seen an action of.
    held_out = [x for t in recipe.validation_tasks for x in by_task[t]]
    for i in order:
        q = usable[int(i)]
        result = retriever.retrieve(q.skills, None, exclude=[*by_task[q.task], *held_out])
        chosen = [usable[j] for j in result.indices]
        examples = [PromptExample.from_demo(d, codec, require_skills=with_skills) for d in chosen]
        kf = q.keyframes[0]
        query = PromptQuery(
            instruction=q.instruction,
            observation=keyframe_observation_text(kf, codec),
            plan=tuple(str(s) for s in q.skills) if with_skills else (),
            objects=scene_voxels(kf.scene, codec),
        )
        prompt = build_prompt(examples, query, codec, style=recipe.style)
        yield TrainingEpisode(
            query_task=q.task,
            query_demo=q.id,
            demo_ids=tuple(d.id for d in chosen),
            demo_tasks=tuple(d.task for d in chosen),
            system=prompt.system,
            user=prompt.user,
            target=target_reply(q, codec, recipe.style),
            split="validation" if q.task in recipe.validation_tasks else "train",
        )
