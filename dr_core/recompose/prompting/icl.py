"""The skill-augmented in-context-learning prompt (paper, Sec. 3.4) and the X-ICM baseline.

Skill-augmented: each demo is ``[instr_i, obs_i, plan_i] -> [(s_1, a_1), ..., (s_K, a_K)]``,
then the query ``[instr, obs, plan]``; the model answers with actions only.
X-ICM baseline (the ablation without skills, style ``xicm``): X-ICM's exact strings (its
``crosstask_icl_agent.py`` system prompt; demos ``['instruction': l, {obj: [x, y, z]}]>[[a_1],
..., [a_K]], `` one after another and the query ``['instruction': l, {...}]>``), no other field.

The prompt is a list of named sections (system, demo 1..N, query), so the dashboard can show
tokens per section and diff two runs, and the demo block stays an identical prefix across the
steps of a rollout (local backends reuse its KV cache).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from dr_core.actions import ActionCodec
from dr_core.data.records import Demo, DiscreteAction
from dr_core.exceptions import DRError
from dr_core.recompose.prompting.observation import keyframe_observation_text, scene_voxels, xicm_observation
from dr_core.recompose.prompting.relative import RelativeStep, demo_steps, step_line

PromptStyle = Literal["skill_augmented", "xicm", "relative"]
PROMPT_STYLES: tuple[str, ...] = ("skill_augmented", "xicm", "relative")


class PromptError(DRError, ValueError):
    """A demo or query cannot be rendered into a prompt."""


_ACTION_FORMAT = (
    "Each action is a list of 7 integers [ix, iy, iz, iroll, ipitch, iyaw, gripper]: the "
    "end-effector position as voxel indices ({pos_range} per axis), its orientation as roll, "
    "pitch and yaw bins of {step:g} degrees ({rot_range}), and the gripper (1 = open, 0 = closed). "
    "Object positions in observations use the same voxel grid."
)

SYSTEM_SKILL_AUGMENTED = (
    "You control a Franka Panda robot arm with a parallel gripper.\n"
    + _ACTION_FORMAT
    + "\nYou are shown demonstrations from other tasks. Each gives the task instruction, the "
    "observation and the skill plan, followed by skill-action pairs: every action is annotated "
    "with the atomic skill it performs, such as Grasp[red_block] or Place[red_block, plate]. "
    "Use the skills to understand what each action does and how skills compose into a task.\n"
    "Then you get a new task with its instruction, observation and a suggested plan. Reply with "
    "the actions for the new task only, as a list of 7-integer lists: [[...], [...], ...]. "
    "Do not write skill labels, explanations or any other text."
)

# The compact style for small models (prompting/relative.py): no observation or repeated plan in
# a demo, positions relative to the skill's reference, one "Skill: [...]" line per action.
SYSTEM_RELATIVE = (
    "You control a Franka Panda robot arm with a parallel gripper. Each action is written after "
    "its atomic skill as Skill: [dx, dy, dz, iroll, ipitch, iyaw, gripper]. dx, dy, dz are the "
    "gripper's target in voxels of {voxel_cm:g} cm relative to the skill's reference: the second "
    "object of a two-object skill, else its object, or the previous target when that object is "
    "in the gripper. iroll, ipitch, iyaw are orientation bins of {step:g} degrees ({rot_range}); "
    "gripper 1 = open, 0 = closed.\n"
    "You are shown demonstrations from other tasks. For the new task, write one line per skill "
    "of its plan, in order: the skill, a colon and its action. Write nothing else."
)

# X-ICM's system prompt, verbatim (github jiaming-zhou/X-ICM, crosstask_icl_agent.py).
SYSTEM_XICM = (
    "You are a Franka Panda robot with a parallel gripper. We provide you with some demos from "
    "some seen tasks, in the format of [task_instruction, observation]>[ 7-dim action_1, 7-dim "
    "action_2, ..., 7-dim action_N ]. Then you will receive an unseen task instruction with a new "
    "observation, and you need to output a list of 7-dim actions that match the trends in the "
    "demos. Do not output anything else."
)


@dataclass(frozen=True, kw_only=True)
class PromptExample:
    """One demonstration as the prompt shows it."""

    instruction: str
    observation: str
    actions: tuple[DiscreteAction, ...]
    skills: tuple[str, ...] = ()  # s_1..s_K aligned with actions (empty for the baseline)
    demo_id: str = ""
    objects: dict[str, list[int]] | None = None  # name -> voxel at o_0 (X-ICM's observation)
    relative: tuple[RelativeStep, ...] = ()  # the pairs with object-relative positions (style relative)

    @property
    def plan(self) -> tuple[str, ...]:
        return self.skills

    @classmethod
    def from_demo(cls, demo: Demo, codec: ActionCodec, *, require_skills: bool = True) -> PromptExample:
        """Instruction, o_0 and the (skill, action) pairs of a library demo."""
        actions = []
        for k, kf in enumerate(demo.segments):
            if kf.action is None:
                raise PromptError(f"demo {demo.id!r}: segment {k + 1} has no action")
            # Re-encoded from the stored pose, so the codec's rotation rounding applies.
            actions.append(codec.reencode(kf.action))
        skills = demo.skills
        if not demo.keyframes[0].scene:
            named = sorted({o for s in skills if s is not None for o in s.objects})
            raise PromptError(
                f"demo {demo.id!r} has no object positions at its first keyframe, and the prompt shows "
                f"each demo's objects; missing: {', '.join(named) or 'every object'}. Give them when "
                "importing (dr import-lerobot --objects FILE), or leave this demo out of the prompt"
            )
        if require_skills and any(s is None for s in skills):
            missing = [k + 1 for k, s in enumerate(skills) if s is None]
            raise PromptError(
                f"demo {demo.id!r}: segments {missing} have no skill label; label them first, "
                "or build the prompt without skills (style 'xicm')"
            )
        return cls(
            instruction=demo.instruction,
            observation=keyframe_observation_text(demo.keyframes[0], codec),
            actions=tuple(actions),
            skills=tuple(str(s) for s in skills) if require_skills else (),
            demo_id=demo.id,
            objects=scene_voxels(demo.keyframes[0].scene, codec),
            relative=demo_steps(demo, codec) if require_skills else (),
        )


@dataclass(frozen=True, kw_only=True)
class PromptQuery:
    """The new task: instruction, current observation and the planner's S_hat."""

    instruction: str
    observation: str
    plan: tuple[str, ...] = ()
    objects: dict[str, list[int]] | None = None  # name -> voxel (X-ICM's observation)


@dataclass(frozen=True, kw_only=True)
class PromptSection:
    name: str  # "system", "demo 1", ..., "query"
    kind: str  # "system" | "demo" | "query"
    text: str
    demo_id: str = ""


def _action_text(a: Sequence[int]) -> str:
    return "[" + ", ".join(str(int(v)) for v in a) + "]"


def count_tokens(text: str, tokenizer: Any) -> int:
    """Tokens of ``text`` for a tokenizer given as a callable or an object with ``encode``."""
    if hasattr(tokenizer, "encode"):
        try:
            ids = tokenizer.encode(text, add_special_tokens=False)
        except TypeError:
            ids = tokenizer.encode(text)
    elif callable(tokenizer):
        ids = tokenizer(text)
    else:
        raise PromptError("tokenizer must be callable or have an encode(text) method")
    return len(ids)


@dataclass(frozen=True, kw_only=True)
class Prompt:
    sections: tuple[PromptSection, ...]
    style: str
    joiner: str = "\n\n"  # between the user turn's sections ("" for X-ICM's run-on string)
    plan: tuple[str, ...] = ()  # the query's S_hat (the relative style's reply has a line per skill)

    @property
    def system(self) -> str:
        return self.sections[0].text

    @property
    def demo_block(self) -> str:
        """Every demo section: the part that stays the same across steps of a rollout."""
        return self.joiner.join(s.text for s in self.sections if s.kind == "demo")

    @property
    def num_demos(self) -> int:
        """Demos really in the prompt (not the nominal k_sim + k_cov)."""
        return sum(s.kind == "demo" for s in self.sections)

    @property
    def user(self) -> str:
        return self.joiner.join(s.text for s in self.sections[1:])

    @property
    def text(self) -> str:
        return "\n\n".join(s.text for s in self.sections)

    def messages(self) -> list[dict[str, str]]:
        """OpenAI-style chat messages: the system prompt, then demos + query as the user turn."""
        return [{"role": "system", "content": self.system}, {"role": "user", "content": self.user}]

    def token_counts(self, tokenizer: Any | Callable[[str], Sequence[int]]) -> dict[str, int]:
        """Tokens per section, plus ``total`` (the sections' sum; chat templates add a few)."""
        counts = {s.name: count_tokens(s.text, tokenizer) for s in self.sections}
        counts["total"] = sum(counts.values())
        return counts

    def to_dict(self) -> dict[str, Any]:
        return {
            "style": self.style,
            "num_demos": self.num_demos,
            "sections": [
                {"name": s.name, "kind": s.kind, "demo_id": s.demo_id, "text": s.text} for s in self.sections
            ],
        }


def check_prompt_style(style: str, error: type[Exception] = PromptError) -> str:
    """``style`` if it is a prompt style, else ``error`` naming the valid ones (each layer
    raises its own error type with the same message)."""
    if style not in PROMPT_STYLES:
        raise error(f"unknown prompt style {style!r}; valid: {', '.join(PROMPT_STYLES)}")
    return style


def _xicm_objects(objects: dict[str, list[int]] | None, what: str) -> dict[str, list[int]]:
    if objects is None:
        raise PromptError(f"{what} has no object voxels; X-ICM's observation needs them")
    return objects


def _render_demo(i: int, ex: PromptExample, with_skills: bool, style: str = "skill_augmented") -> str:
    if style == "relative":
        if not ex.relative:
            raise PromptError(f"demo {ex.demo_id or i} has no relative steps; build it with its skill labels")
        lines = "\n".join(step_line(s.skill, s.action) for s in ex.relative)
        return f"Demonstration {i}: {ex.instruction}\n{lines}"
    if not with_skills:
        # X-ICM: f"{obs}>{actions}, " with actions as Python's repr of a list of lists.
        obs = xicm_observation(ex.instruction, _xicm_objects(ex.objects, f"demo {ex.demo_id or i}"))
        return f"{obs}>[{', '.join(_action_text(a) for a in ex.actions)}], "
    if len(ex.skills) != len(ex.actions):
        raise PromptError(
            f"demo {ex.demo_id or i}: {len(ex.skills)} skills for {len(ex.actions)} actions; "
            "each action needs its skill label"
        )
    pairs = "\n".join(f"({s}, {_action_text(a)})" for s, a in zip(ex.skills, ex.actions, strict=True))
    return (
        f"Demonstration {i}\n"
        f"instruction: {ex.instruction}\n"
        f"observation: {ex.observation}\n"
        f"plan: {', '.join(ex.skills)}\n"
        f"skill-action pairs:\n{pairs}"
    )


def _render_query(q: PromptQuery, with_skills: bool, style: str = "skill_augmented") -> str:
    if style == "relative":
        if not q.plan:
            raise PromptError(
                "the relative prompt needs the query's plan: its reply has one line per plan skill"
            )
        return f"New task: {q.instruction}\nplan: {', '.join(q.plan)}"
    if not with_skills:
        return f"{xicm_observation(q.instruction, _xicm_objects(q.objects, 'the query'))}>"
    plan = ", ".join(q.plan) if q.plan else "(none)"
    return f"New task\ninstruction: {q.instruction}\nobservation: {q.observation}\nplan: {plan}\nactions:"


def build_prompt(
    demos: Sequence[PromptExample],
    query: PromptQuery,
    codec: ActionCodec,
    style: PromptStyle = "skill_augmented",
) -> Prompt:
    """Render the prompt; the same inputs always give the same text."""
    check_prompt_style(style)
    with_skills = style != "xicm"
    fmt = {
        "pos_range": f"0-{codec.voxels - 1}",
        "rot_range": f"0-{codec.rot_bins - 1}",
        "step": codec.rot_step_deg,
        "voxel_cm": round(100 * float(codec.resolution.mean()), 2),
    }
    systems = {"skill_augmented": SYSTEM_SKILL_AUGMENTED, "relative": SYSTEM_RELATIVE}
    system = systems[style].format(**fmt) if with_skills else SYSTEM_XICM
    sections = [PromptSection(name="system", kind="system", text=system)]
    for i, ex in enumerate(demos, start=1):
        sections.append(
            PromptSection(
                name=f"demo {i}",
                kind="demo",
                text=_render_demo(i, ex, with_skills, style),
                demo_id=ex.demo_id,
            )
        )
    sections.append(PromptSection(name="query", kind="query", text=_render_query(query, with_skills, style)))
    return Prompt(
        sections=tuple(sections), style=style, joiner="\n\n" if with_skills else "", plan=tuple(query.plan)
    )
