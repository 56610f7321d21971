"""The planning agent pi_plan: instruction + scene state -> predicted skill sequence S_hat.

Paper sec. 3.3.1 / Alg. 1 phase 1: "extract scene state from o^q; generate skill sequence
S_hat <- pi_plan(l^q, scene state)", the scene state being discretised object coordinates and
the gripper state. The reply is forced into the skill-label grammar over the vocabulary and the
scene's object names (local backends while decoding; remote ones by guided decoding or
validate-and-retry), then parsed with :func:`dr_core.decompose.skills.parse_plan`.
"""

from __future__ import annotations

import re
import time
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dr_core.actions import ActionCodec
from dr_core.data.records import Keyframe, ObjectState
from dr_core.decompose.skills import SkillLabel, Vocabulary, default_vocabulary, format_plan
from dr_core.exceptions import DRError
from dr_core.llm import (
    ChatMessage,
    Completion,
    ConstraintFailedError,
    ConstraintViolation,
    GenerationSettings,
    LLMClient,
    SkillPlanConstraint,
)
from dr_core.retrieve.planner.clauses import split_clauses
from dr_core.retrieve.planner.examples import PlanExample, PlanExampleIndex
from dr_core.retrieve.planner.grounding import ground_plan


class PlanningError(DRError):
    """The planner could not produce a valid plan (every attempt is in ``attempts``)."""

    def __init__(self, message: str, *, attempts: list[tuple[str, str]] | None = None):
        super().__init__(message)
        self.attempts = attempts or []


def mention_order(objects: Collection[str], instruction: str) -> list[str]:
    """Object names ordered by where the instruction names them (``red_block`` as "red
    block"), unnamed ones after, by name."""
    text = " ".join(re.findall(r"[a-z0-9]+", instruction.lower()))

    def where(name: str) -> int:
        phrase = " ".join(re.findall(r"[a-z0-9]+", name.lower()))
        m = re.search(rf"\b{re.escape(phrase)}\b", text) if phrase else None
        return m.start() if m else len(text) + 1

    return sorted(objects, key=lambda n: (where(n), n))


@dataclass(frozen=True, kw_only=True)
class SceneState:
    """What the planner sees: object positions (metres, world frame) and the gripper."""

    objects: Mapping[str, tuple[float, float, float]]
    gripper_open: bool
    gripper_position: tuple[float, float, float] | None = None
    movable_objects: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.objects:
            raise PlanningError("the scene state needs at least one named object to plan over")
        objs = {}
        for name, pos in self.objects.items():
            p = pos.position if isinstance(pos, ObjectState) else pos
            arr = np.asarray(p, dtype=float)
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise PlanningError(f"object {name!r}: position must be 3 finite numbers (metres), got {p!r}")
            objs[str(name)] = tuple(float(v) for v in arr)
        object.__setattr__(self, "objects", objs)
        object.__setattr__(self, "movable_objects", tuple(self.movable_objects))

    @classmethod
    def from_keyframe(cls, keyframe: Keyframe, movable_objects: Collection[str] = ()) -> SceneState:
        """The scene state of a keyframe (its object states and gripper)."""
        return cls(
            objects={k: v.position for k, v in keyframe.scene.items()},
            gripper_open=keyframe.gripper_open,
            gripper_position=keyframe.gripper_pose.position,
            movable_objects=tuple(sorted(movable_objects)),
        )

    @classmethod
    def coerce(cls, scene: Any, movable_objects: Collection[str] = ()) -> SceneState:
        """A SceneState from a SceneState, an env ``Observation`` (``objects``, ``gripper_pose``)
        or a :class:`~dr_core.data.records.Keyframe` (``scene``)."""
        if isinstance(scene, SceneState):
            return scene
        if isinstance(scene, Keyframe):
            return cls.from_keyframe(scene, movable_objects)
        objects = getattr(scene, "objects", None)
        if isinstance(objects, Mapping):
            pose = getattr(scene, "gripper_pose", None)
            return cls(
                objects={k: (v.position if isinstance(v, ObjectState) else v) for k, v in objects.items()},
                gripper_open=bool(scene.gripper_open),
                gripper_position=pose.position if pose is not None else None,
                movable_objects=tuple(sorted(movable_objects)),
            )
        raise PlanningError(
            f"cannot read a scene state from {type(scene).__name__}; pass a SceneState, an "
            "Observation (objects, gripper_open, gripper_pose) or a Keyframe"
        )

    def describe(self, codec: ActionCodec, instruction: str = "") -> str:
        """Scene text with voxel positions, e.g. ``red_block: [52, 40, 3]``: the objects the
        instruction names first, in the order it names them, then the rest by name (a small
        model tends to take the first object listed; the named one should be it)."""
        names = mention_order(self.objects, instruction)
        vox = codec.voxelize(np.array([self.objects[n] for n in names]))
        lines = [f"- {n}: [{', '.join(str(int(v)) for v in row)}]" for n, row in zip(names, vox, strict=True)]
        if self.movable_objects:
            lines.append(f"Movable objects: {', '.join(self.movable_objects)}")
        grip = "open" if self.gripper_open else "closed"
        if self.gripper_position is not None:
            g = codec.voxelize(np.array([self.gripper_position]))[0]
            lines.append(f"Gripper: {grip}, at [{', '.join(str(int(v)) for v in g)}]")
        else:
            lines.append(f"Gripper: {grip}")
        return "\n".join(lines)


@dataclass(frozen=True)
class GraspRule:
    """What the env's task registry says can be grasped in its scene of a task.

    It binds only a query whose objects are exactly ``objects``: the same task name on another
    env (an RLBench scene, other object names) is not the registry's scene."""

    objects: tuple[str, ...]
    graspable: tuple[str, ...]

    def graspable_in(self, scene_objects: Collection[str]) -> tuple[str, ...] | None:
        return self.graspable if set(scene_objects) == set(self.objects) else None


@dataclass(frozen=True, kw_only=True)
class Plan:
    """The predicted skill sequence and how it was obtained (for the decision trace)."""

    labels: tuple[SkillLabel, ...]
    messages: tuple[ChatMessage, ...]
    completion: Completion
    warnings: tuple[str, ...] = ()
    latency_s: float = 0.0
    errors: tuple[str, ...] = field(default=())  # why earlier replies were rejected
    examples: tuple[dict[str, Any], ...] = ()  # the library demos shown as examples
    clauses: tuple[str, ...] = ()  # the instruction's clauses, each planned on its own
    replies: tuple[str, ...] = ()  # the model's reply per clause
    grounding: tuple[str, ...] = ()  # objects re-bound to the instruction's (see grounding.py)
    calls: tuple[dict[str, Any], ...] = ()  # per LLM request: its tokens and seconds (llm_call)

    @property
    def text(self) -> str:
        return format_plan(self.labels)

    # A Plan reads as the sequence of its labels (the predictors' Planner protocol).
    def __iter__(self):
        return iter(self.labels)

    def __len__(self) -> int:
        return len(self.labels)

    def __getitem__(self, i: int) -> SkillLabel:
        return self.labels[i]

    def to_dict(self) -> dict[str, Any]:
        return {
            "plan": [str(x) for x in self.labels],
            "messages": [m.to_dict() for m in self.messages],
            "completion": self.completion.to_dict(),
            "warnings": list(self.warnings),
            "latency_s": self.latency_s,
            "errors": list(self.errors),
            "examples": [dict(e) for e in self.examples],
            "clauses": list(self.clauses),
            "replies": list(self.replies),
            "grounding": list(self.grounding),
            "calls": [dict(c) for c in self.calls],
        }

    def summary(self) -> dict[str, Any]:
        """What a decision trace keeps of the plan: the reply, the examples, the errors."""
        return {
            "clauses": list(self.clauses),
            "replies": list(self.replies) or [self.completion.text],
            "examples": [e["demo_id"] for e in self.examples],
            "latency_s": round(self.latency_s, 3),
            "errors": list(self.errors),
            "warnings": list(self.warnings),
            "grounding": list(self.grounding),
            "calls": [dict(c) for c in self.calls],
        }


def llm_call(c: Completion) -> dict[str, Any]:
    """One request's cost: prompt tokens (of them, served from a cached prefix), reply tokens,
    and seconds in all and of prefill (None where the backend does not measure it)."""
    return {
        "prompt_tokens": c.prompt_tokens,
        "cached_prefix_tokens": c.cached_prefix_tokens,
        "completion_tokens": c.completion_tokens,
        "latency_s": round(c.latency_s, 4),
        "prefill_s": None if c.prefill_s is None else round(c.prefill_s, 4),
        "replayed": c.replayed,
    }


# Only used without a library to draw examples from. It follows the shipped library's
# conventions (approach in two Reach, Move then Insert before Release), so copying it leaves no
# bigram that no demo has.
EXAMPLE = (
    "Instruction: put the cube in the bowl\n"
    "Scene objects (voxel [ix, iy, iz]):\n- bowl: [60, 30, 1]\n- cube: [50, 40, 2]\n"
    "Gripper: open, at [50, 50, 30]\n"
    "Plan: Reach[cube], Reach[cube], Grasp[cube], Lift[cube], Move[cube, bowl], Insert[cube, bowl], "
    "Release[cube]"
)


def system_prompt(
    vocabulary: Vocabulary, codec: ActionCodec, max_steps: int, *, with_example: bool = True
) -> str:
    """The planner's instructions: the skill grammar, the verbs, the coordinates (and the fixed
    example, when the library gives none)."""
    verbs = "\n".join(f"- {v.arity_text}: {v.description}" for v in vocabulary)
    cm = float(np.mean(codec.resolution)) * 100
    return (
        "You are the planning agent of a robot arm with a parallel gripper. Given a task "
        "instruction and the scene state, write the sequence of atomic skills that completes "
        "the task.\n"
        "Each skill is Verb[object] or Verb[object1, object2], using only these verbs:\n"
        f"{verbs}\n"
        "Rules: use only object names from the scene; Grasp closes the gripper on a movable "
        f"object and {vocabulary.release_verb} opens it; a two-object skill is "
        "Verb[moved_object, target].\n"
        f"Positions are voxel indices [ix, iy, iz] on a {codec.voxels}-voxel grid per axis "
        f"(about {cm:.0f} cm per voxel, z up).\n"
        f"Reply with at most {max_steps} skills separated by ', ' on one line, nothing else."
        + (f"\n\nExample:\n{EXAMPLE}" if with_example else "")
    )


def user_prompt(instruction: str, scene: SceneState, codec: ActionCodec) -> str:
    return (
        f"Instruction: {instruction.strip()}\n"
        f"Scene objects (voxel [ix, iy, iz]):\n{scene.describe(codec, instruction)}\n"
        "Plan:"
    )


class PlanningAgent:
    """pi_plan over any :class:`~dr_core.llm.LLMClient`.

    Args:
        llm: the chat model (the paper: Qwen2.5-7B-Instruct; offline: the embedded SmolLM2).
        codec: voxelises positions for the prompt: the predictor's codec (the library's or the env's).
        max_steps: most skills in a plan.
        max_attempts: validate-and-retry rounds when the client itself does not enforce the
            grammar (clients built on :class:`~dr_core.llm.BaseClient` retry on their own).
        constrained: False sends no grammar (for measuring what the grammar buys).
        movable_objects: the task's graspable objects, from the env's task registry (only
            for the physical-sense warnings; plans over any scene object are allowed).
        examples: the library's demos as a :class:`PlanExampleIndex`: the ``num_examples``
            nearest to each query (by instruction and scene) are shown as earlier chat turns
            with their labels. None: the fixed example of the system prompt.
        split_clauses: plan a compound instruction clause by clause (with examples only).
        grasp_rule: the env's task registry's scene and its graspable objects: on a query
            whose objects are that scene's, a Grasp may name only those (maybe none: a door is
            closed, not grasped). None, or another env's scene: any scene object.
        ground: re-bind the plan's objects to those the instruction names
            (:mod:`dr_core.retrieve.planner.grounding`); False keeps the model's objects as decoded.
    """

    def __init__(
        self,
        llm: LLMClient,
        *,
        codec: ActionCodec,
        vocabulary: Vocabulary | None = None,
        max_steps: int = 20,
        max_attempts: int = 3,
        settings: GenerationSettings | None = None,
        constrained: bool = True,
        movable_objects: Collection[str] = (),
        examples: PlanExampleIndex | None = None,
        num_examples: int = 4,
        split_clauses: bool = True,
        ground: bool = True,
        grasp_rule: GraspRule | None = None,
    ):
        self.llm = llm
        self.codec = codec
        self.vocabulary = vocabulary or default_vocabulary()
        self.max_steps = max_steps
        self.max_attempts = max(1, int(max_attempts))
        # A label is ~8 tokens: max_steps of them must fit.
        self.settings = settings or GenerationSettings(max_new_tokens=12 * max_steps, temperature=0.0)
        self.constrained = constrained
        self.movable_objects = tuple(sorted(movable_objects))
        self.examples = examples if examples is not None and len(examples) else None
        self.num_examples = int(num_examples)
        self.split_clauses = bool(split_clauses)
        self.ground = bool(ground)
        self.grasp_rule = grasp_rule
        self._constraint: SkillPlanConstraint | None = None
        self.source = "planner"
        self.last_plan: Plan | None = None  # the latest plan, for the decision trace

    def constraint(self, scene: SceneState) -> SkillPlanConstraint:
        """The plan grammar over this scene's objects (kept while the object set is the same:
        a rollout re-plans over one scene, and building the automaton is not free)."""
        key = tuple(sorted(scene.objects))
        graspable = self.grasp_rule.graspable_in(key) if self.grasp_rule is not None else None
        if (
            self._constraint is None
            or self._constraint.objects != key
            or self._constraint.graspable != graspable
        ):
            self._constraint = SkillPlanConstraint(
                objects=key, vocabulary=self.vocabulary, max_steps=self.max_steps, graspable=graspable
            )
        return self._constraint

    def nearest_examples(self, instruction: str, scene: SceneState) -> list[PlanExample]:
        """The library demos shown for this query (least similar first), or none."""
        if self.examples is None:
            return []
        return self.examples.nearest(instruction, list(scene.objects), k=self.num_examples)

    def build_messages(self, instruction: str, scene: SceneState | Any) -> list[ChatMessage]:
        """The system message, one user/assistant turn per library example, the query."""
        scene = SceneState.coerce(scene, self.movable_objects)
        if not instruction or not instruction.strip():
            raise PlanningError("the planner needs a non-empty task instruction")
        examples = self.nearest_examples(instruction, scene)
        out = [
            ChatMessage(
                role="system",
                content=system_prompt(self.vocabulary, self.codec, self.max_steps, with_example=not examples),
            )
        ]
        for e in examples:
            ex_scene = SceneState(
                objects=dict(e.objects),
                gripper_open=e.gripper_open,
                gripper_position=e.gripper_position,
                movable_objects=e.movable_objects,
            )
            out.append(ChatMessage(role="user", content=user_prompt(e.instruction, ex_scene, self.codec)))
            out.append(ChatMessage(role="assistant", content=", ".join(e.plan)))
        out.append(ChatMessage(role="user", content=user_prompt(instruction, scene, self.codec)))
        return out

    def clauses(self, instruction: str) -> list[str]:
        """The clauses planned one by one (see :mod:`dr_core.retrieve.planner.clauses`): a compound
        instruction is cut only when the library gives examples to plan its parts from."""
        if self.examples is None or not self.split_clauses:
            return [instruction]
        return split_clauses(instruction, self.examples.verbs)

    def plan(self, instruction: str, scene: SceneState | Any) -> Plan:
        """Predict S_hat from a :class:`SceneState`, an env Observation or a Keyframe.

        Raises :class:`PlanningError` (with every attempt) when no valid plan comes back.
        """
        t0 = time.perf_counter()
        scene = SceneState.coerce(scene, self.movable_objects)
        if not instruction or not instruction.strip():
            raise PlanningError("the planner needs a non-empty task instruction")
        clauses = self.clauses(instruction)
        if len(clauses) == 1:
            self.last_plan = self._plan_one(instruction, scene, t0)
            return self.last_plan
        parts = [self._plan_one(c, scene, time.perf_counter()) for c in clauses]
        labels = tuple(lab for p in parts for lab in p.labels)[: self.max_steps]
        self.last_plan = Plan(
            labels=labels,
            messages=tuple(m for p in parts for m in p.messages),
            completion=parts[-1].completion,
            warnings=tuple(self.check(labels, scene)),
            latency_s=time.perf_counter() - t0,
            errors=tuple(e for p in parts for e in p.errors),
            grounding=tuple(g for p in parts for g in p.grounding),
            examples=tuple(e for p in parts for e in p.examples),
            clauses=tuple(clauses),
            replies=tuple(p.completion.text for p in parts),
            calls=tuple(c for p in parts for c in p.calls),
        )
        return self.last_plan

    def _plan_one(self, instruction: str, scene: SceneState, t0: float) -> Plan:
        constraint = self.constraint(scene)
        examples = self.nearest_examples(instruction, scene) if instruction and instruction.strip() else []
        messages = self.build_messages(instruction, scene)
        msgs = list(messages)
        attempts: list[tuple[str, str]] = []
        calls: list[dict[str, Any]] = []
        for _ in range(self.max_attempts):
            try:
                c = self.llm.complete(msgs, self.settings, constraint if self.constrained else None)
            except ConstraintFailedError as e:
                raise PlanningError(f"no valid plan for {instruction!r}: {e}", attempts=e.attempts) from None
            calls.append(llm_call(c))
            attempts.extend((c.text, err) for err in c.errors)  # rounds the client retried itself
            try:
                labels = c.value if c.value is not None else constraint.validate(c.text)
            except ConstraintViolation as e:  # a client that did not check the grammar itself
                attempts.append((c.text, str(e)))
                msgs = [
                    *msgs,
                    ChatMessage(role="assistant", content=c.text),
                    ChatMessage(role="user", content=constraint.feedback(str(e))),
                ]
                continue
            grounding: tuple[str, ...] = ()
            if self.ground:
                v = self.vocabulary
                g = ground_plan(
                    labels,
                    instruction,
                    scene.objects,
                    scene.movable_objects or self.movable_objects,
                    grasp_verb=v.grasp_verb,
                    release_verb=v.release_verb,
                )
                labels, grounding = g.labels, g.changes
            return Plan(
                labels=tuple(labels),
                messages=tuple(messages),
                completion=c,
                warnings=tuple(self.check(labels, scene)),
                latency_s=time.perf_counter() - t0,
                errors=tuple(err for _, err in attempts),
                examples=tuple(e.to_dict() for e in examples),
                clauses=(instruction,),
                replies=(c.text,),
                grounding=grounding,
                calls=tuple(calls),
            )
        detail = "; ".join(f"attempt {i + 1}: {err}" for i, (_, err) in enumerate(attempts))
        raise PlanningError(
            f"no valid plan for {instruction!r} in {self.max_attempts} attempts: {detail}", attempts=attempts
        )

    def check(self, labels: Sequence[SkillLabel], scene: SceneState) -> list[str]:
        """Physical-sense warnings (a plan is a retrieval hint, so these never reject it)."""
        out: list[str] = []
        held = None if scene.gripper_open else "?"
        grasp, release = self.vocabulary.grasp_verb, self.vocabulary.release_verb
        for i, lab in enumerate(labels):
            step = f"step {i + 1} ({lab})"
            if lab.verb == grasp:
                if held is not None:
                    out.append(f"{step}: grasps while the gripper already holds something")
                if scene.movable_objects and lab.objects[0] not in scene.movable_objects:
                    out.append(
                        f"{step}: {lab.objects[0]!r} is not movable; "
                        f"movable: {', '.join(scene.movable_objects)}"
                    )
                held = lab.objects[0]
            elif lab.verb == release:
                if held is None:
                    out.append(f"{step}: releases with nothing grasped")
                held = None
        return out
