"""The planner's in-context examples: the library's own demos nearest to the query.

The planning prompt teaches by example. A fixed hand-written example teaches its own labelling
conventions (and bigrams no demo has); the nearest seen demos, with their cleaned labels, teach
the library's: the plans the retriever and the recomposer can then serve. Nearness is the
instruction's words (its first word, the action, counting half) and the scene's object-name
words (Jaccard), so "put the green block on the
plate" finds "put the green block in the bin" and the pick-and-lift demos of that block.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dr_core.data.records import Demo

# Words that say nothing about the task; prepositions stay ("in" the bin vs "on" the plate).
_STOP = frozenset({"the", "a", "an", "it", "its", "then", "and", "of"})


def _words(text: str) -> frozenset[str]:
    return frozenset(w for w in re.findall(r"[a-z0-9]+", text.lower()) if w not in _STOP)


def _scene_words(names: Sequence[str]) -> frozenset[str]:
    return frozenset(w for n in names for w in re.split(r"[^a-z0-9]+", n.lower()) if w)


def _first_word(text: str) -> str:
    m = re.match(r"\s*([a-z]+)", text.lower())
    return m.group(1) if m else ""


def _jaccard(a: frozenset[str], b: frozenset[str]) -> float:
    return len(a & b) / len(a | b) if a or b else 0.0


def _movable(task: str) -> tuple[str, ...]:
    from dr_core.envs import task_info
    from dr_core.envs.exceptions import UnknownTaskError

    try:
        return tuple(sorted(task_info(task).movable_objects))
    except UnknownTaskError:
        return ()


@dataclass(frozen=True, kw_only=True)
class PlanExample:
    """One seen demo as the planner shows it: instruction, first-frame scene, its plan."""

    demo_id: str
    task: str
    instruction: str
    objects: tuple[tuple[str, tuple[float, float, float]], ...]  # name, position (m), sorted
    gripper_open: bool
    gripper_position: tuple[float, float, float] | None = None
    movable_objects: tuple[str, ...] = ()  # from the env's task registry, where it knows the task
    plan: tuple[str, ...]
    score: float = 0.0

    def to_dict(self) -> dict[str, object]:
        return {
            "demo_id": self.demo_id,
            "task": self.task,
            "instruction": self.instruction,
            "plan": list(self.plan),
            "score": round(self.score, 4),
        }


class PlanExampleIndex:
    """Every fully labelled library demo, ranked for a query by instruction and scene words.

    Args:
        examples: the candidates (see :meth:`from_demos`).
        instruction_weight: weight of the instruction's words against the scene's (0..1).
    """

    def __init__(self, examples: Sequence[PlanExample], instruction_weight: float = 0.7):
        self.examples = list(examples)
        self.instruction_weight = float(instruction_weight)
        self._instr = [_words(e.instruction) for e in self.examples]
        self._scene = [_scene_words([n for n, _ in e.objects]) for e in self.examples]
        self._verb = [_first_word(e.instruction) for e in self.examples]
        # Words that start a task instruction in this library (where a compound one is cut).
        self.verbs = frozenset(v for v in self._verb if v)

    @classmethod
    def from_demos(cls, demos: Sequence[Demo]) -> PlanExampleIndex:
        """The demos whose every segment is labelled (a partly labelled plan would teach gaps)."""
        out = []
        for d in demos:
            skills = d.skills
            if not skills or any(s is None for s in skills):
                continue
            kf = d.keyframes[0]
            out.append(
                PlanExample(
                    demo_id=d.id,
                    task=d.task,
                    instruction=d.instruction,
                    objects=tuple(
                        (n, tuple(float(v) for v in kf.scene[n].position))  # type: ignore[misc]
                        for n in sorted(kf.scene)
                    ),
                    gripper_open=bool(kf.gripper_open),
                    gripper_position=tuple(float(v) for v in kf.gripper_pose.position),  # type: ignore[arg-type]
                    movable_objects=_movable(d.task),
                    plan=tuple(str(s) for s in skills),
                )
            )
        return cls(out)

    def __len__(self) -> int:
        return len(self.examples)

    def nearest(
        self, instruction: str, objects: Sequence[str], k: int = 4, per_task: int = 2
    ) -> list[PlanExample]:
        """The ``k`` nearest examples with distinct instructions (at most ``per_task`` from one
        task, so a composite task also sees its parts), least similar first: the nearest sits
        right before the query, where a small model copies from."""
        if not self.examples or k < 1:
            return []
        qi, qs, qv = _words(instruction), _scene_words(objects), _first_word(instruction)
        w = self.instruction_weight
        # The instruction's first word is its action ("close" the drawer): half its score.
        scores = np.array(
            [
                w * (0.5 * _jaccard(qi, ei) + 0.5 * (qv == ev)) + (1 - w) * _jaccard(qs, es)
                for ei, es, ev in zip(self._instr, self._scene, self._verb, strict=True)
            ]
        )
        chosen: list[PlanExample] = []
        seen_instr: set[str] = set()
        tasks: dict[str, int] = {}
        for i in np.argsort(-scores, kind="stable"):
            e = self.examples[int(i)]
            if e.instruction in seen_instr or tasks.get(e.task, 0) >= per_task:
                continue
            seen_instr.add(e.instruction)
            tasks[e.task] = tasks.get(e.task, 0) + 1
            chosen.append(PlanExample(**{**e.__dict__, "score": float(scores[int(i)])}))
            if len(chosen) == k:
                break
        return chosen[::-1]
