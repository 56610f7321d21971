"""The retargeting baseline (``--predictor recompose``, the reports' "recomposer"): skill-action
pairs from retrieved demos, re-targeted to the query scene with no LLM. The paper's Recompose
step is the skill-augmented ICL prompt (:mod:`dr_core.recompose.predictors.icl`); this is the baseline
that shows what the LLM adds.

For each planned skill it takes the best matching (skill, action) pair of the retrieved demos
(same verb and arity; a pair whose previous verb also matches the plan's is preferred, then
retrieval rank) and moves it into the query scene:

- by an **object-relative offset**: the demo action's position relative to its anchor object
  (the target of a two-object skill, else the object) is applied to the same anchor in the
  query scene;
- **relative to the previous action** when the anchor is the object in the gripper (Lift,
  Release, Move of a held object), since its position then follows the gripper.

Orientation and gripper come from the demo action. It shows how much the LLM adds over plain
recomposition, and runs offline with no model at all.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from dr_core.config import RetrievalConfig
from dr_core.data.records import Demo, Keyframe
from dr_core.decompose.skills import SkillLabel
from dr_core.decompose.skills.label_rules import held_after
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
from dr_core.retrieve.selection import RANDOM_SEED, SELECTIONS


@dataclass(frozen=True, kw_only=True)
class _Pair:
    demo: int  # library position
    segment: int  # 1-based keyframe index k
    rank: int  # 0 for retrieved demos in rank order, then the rest of the library


def _object_position(kf: Keyframe, demo: Demo, name: str) -> np.ndarray | None:
    state = kf.scene.get(name) or demo.keyframes[0].scene.get(name)
    return None if state is None else np.asarray(state.position, dtype=float)


class RetargetBaseline:
    """Plan -> dual-library retrieval -> re-targeted skill-action pairs (no LLM)."""

    def __init__(
        self,
        library: SkillLibrary,
        planner: Planner,
        retrieval: RetrievalConfig | None = None,
        name: str = "recompose",
        *,
        selection: str = "dual",
        random_seed: int = RANDOM_SEED,
    ):
        self.library = library
        self.planner = planner
        self.codec = library.codec
        self.name = name
        self.retrieval = retrieval or RetrievalConfig()
        if selection not in SELECTIONS:
            raise PredictorError(f"unknown demo selection {selection!r}; valid: {', '.join(SELECTIONS)}")
        self.selection = selection
        self.random_seed = random_seed
        self._queries = 0  # a random selection draws anew for every query (as X-ICM's baseline)

    def _candidates(self, order: list[int]) -> dict[tuple[str, int], list[_Pair]]:
        by_key: dict[tuple[str, int], list[_Pair]] = {}
        rest = [i for i in range(len(self.library.demos)) if i not in set(order)]
        for rank, i in enumerate(order + rest):
            for k, kf in enumerate(self.library.demos[i].keyframes[1:], start=1):
                if kf.label is not None and kf.action is not None:
                    by_key.setdefault((kf.label.verb, len(kf.label.objects)), []).append(
                        _Pair(demo=i, segment=k, rank=rank)
                    )
        return by_key

    def _choose(self, pairs: list[_Pair], skill: SkillLabel, prev_verb: str | None) -> _Pair:
        """Prefer a pair on the same objects, then the same anchor object, then the same
        previous verb, then the better retrieval rank."""
        anchor = skill.objects[-1]

        def key(p: _Pair) -> tuple[int, int, int, int]:
            d = self.library.demos[p.demo]
            label = d.keyframes[p.segment].label
            before = d.keyframes[p.segment - 1].label
            same = 0 if label.objects == skill.objects else 1 if label.objects[-1] == anchor else 2
            context = 0 if (before.verb if before is not None else None) == prev_verb else 1
            return (same, context, p.rank, p.segment)

        return min(pairs, key=key)

    def predict(self, query: PredictorQuery) -> Decision:
        timings: dict[str, float] = {}
        t = time.perf_counter()
        try:
            plan = list(self.planner.plan(query.instruction, query.observation))
        except DRError as e:
            return Decision(
                actions=(),
                trace=DecisionTrace(predictor=self.name, error=f"planner failed: {e}"),
                failure="plan_failure",
            )
        timings["plan"] = time.perf_counter() - t
        if not plan:
            return Decision(
                actions=(),
                trace=DecisionTrace(predictor=self.name, error="the planner returned no skills"),
                failure="plan_failure",
            )

        t = time.perf_counter()
        from dr_core.recompose.predictors.icl import query_draw_seed

        result = self.library.select(
            plan,
            query.observation,
            self.retrieval,
            selection=self.selection,
            seed=query_draw_seed(self.random_seed, self._queries),
        )
        self._queries += 1
        timings["retrieval"] = time.perf_counter() - t

        t = time.perf_counter()
        pairs = self._candidates(result.indices)
        obs = query.observation
        prev_pos = np.asarray(obs.gripper_pose.position, dtype=float)
        held: str | None = None
        actions, skills, notes, sources = [], [], [], []
        prev_verb: str | None = None
        for j, skill in enumerate(plan):
            options = pairs.get((skill.verb, len(skill.objects)))
            if not options:
                notes.append(
                    f"step {j + 1} {skill}: no demo in the library has a {skill.verb} segment; skipped"
                )
                continue
            p = self._choose(options, skill, prev_verb)
            demo = self.library.demos[p.demo]
            kf, before = demo.keyframes[p.segment], demo.keyframes[p.segment - 1]
            a = kf.action
            assert a is not None and kf.label is not None
            pos = self._retarget(
                skill, kf.label, demo, before, np.asarray(a.position), prev_pos, held, obs, notes, j
            )
            pos, clipped = self.codec.clip_position(pos)
            if clipped:
                notes.append(f"step {j + 1} {skill}: target clipped into the workspace")
            disc = self.codec.encode(pos, a.quat_wxyz, a.gripper_open)
            actions.append(disc)
            skills.append(str(skill))
            sources.append(
                {"skill": str(skill), "demo_id": demo.id, "segment": p.segment, "label": str(kf.label)}
            )
            prev_pos = np.asarray(self.codec.decode(disc)[0])
            held = held_after(skill, held)
            prev_verb = skill.verb
        timings["recompose"] = time.perf_counter() - t
        trace = DecisionTrace(
            predictor=self.name,
            plan=tuple(str(s) for s in plan),
            plan_source=getattr(self.planner, "source", "planner"),
            retrieval={"selection": self.selection, **result.to_dict(), "pairs": sources},
            actions=tuple(actions),
            skills=tuple(skills),
            timings_s=timings,
            notes=tuple(notes),
            # The recomposer has no prompt: the demos it recomposes from play that part.
            demos_in_prompt=len(result.indices),
            planner=planner_details(self.planner),
            rotation_rounding=self.codec.rotation_rounding,
        )
        return Decision(actions=tuple(actions), trace=trace, failure="" if actions else "no_matching_skills")

    def _retarget(
        self,
        skill: SkillLabel,
        demo_label: SkillLabel,
        demo: Demo,
        before: Keyframe,
        demo_pos: np.ndarray,
        prev_pos: np.ndarray,
        held: str | None,
        obs: Any,
        notes: list[str],
        j: int,
    ) -> np.ndarray:
        anchor_i = 1 if len(skill.objects) == 2 else 0
        anchor = skill.objects[anchor_i]
        demo_anchor = demo_label.objects[anchor_i]
        demo_prev = np.asarray(before.gripper_pose.position, dtype=float)
        if anchor == held or anchor not in obs.objects:
            if anchor != held:
                notes.append(
                    f"step {j + 1} {skill}: {anchor!r} is not in the scene; moved relative to the last action"
                )
            return prev_pos + (demo_pos - demo_prev)
        demo_anchor_pos = _object_position(before, demo, demo_anchor)
        if demo_anchor_pos is None:
            notes.append(
                f"step {j + 1} {skill}: demo {demo.id} has no position for {demo_anchor!r}; "
                "moved relative to the last action"
            )
            return prev_pos + (demo_pos - demo_prev)
        return np.asarray(obs.objects[anchor].position, dtype=float) + (demo_pos - demo_anchor_pos)
