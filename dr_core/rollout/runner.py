"""The closed-loop rollout runner: predicted actions executed in an env, one record per step.

As in X-ICM, the predictor is queried again with the new observation when its action queue is
empty (``requery_every=None``), or after every k executed actions as an option, until the task
succeeds or the step limit is reached. An episode that ends early says why.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from dr_core.data.records import DiscreteAction
from dr_core.exceptions import DRError
from dr_core.recompose.predictors.base import Decision, Predictor, PredictorQuery

# Why an episode ended.
OUTCOMES = (
    "success",
    "step_limit",
    "parse_failure",
    "llm_error",
    "plan_failure",
    "no_matching_skills",
    "unreachable",
    "collision",
    "blocked",
    "invalid_action",
    "env_error",
    "stopped",
)

# What an episode is doing, as ``on_stage(stage, step)`` reports it: ``reset`` once the env
# has reset (step 0), ``deciding`` while the predictor works out the actions from step
# ``step`` on, ``stepping`` while the env executes step ``step``.
STAGES = ("reset", "deciding", "stepping")


class EpisodeStopped(DRError):
    """Raised from inside an env step (e.g. by a controller tick hook) to end it now: the
    episode ends as ``stopped`` with the steps completed before it."""


@dataclass(frozen=True, kw_only=True)
class StepRecord:
    step: int  # 1-based
    decision: int  # which decision produced this action (0-based)
    skill: str  # the skill the action was meant to perform, where known
    action: DiscreteAction
    target_position: tuple[float, float, float]
    executed_position: tuple[float, float, float]
    executed_quat_wxyz: tuple[float, float, float, float]
    gripper_open: bool
    reward: float
    status: str  # "ok" or the failure reason of the step
    message: str = ""
    clipped: bool = False
    wall_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "decision": self.decision,
            "skill": self.skill,
            "action": list(self.action),
            "target_position": list(self.target_position),
            "executed_position": list(self.executed_position),
            "executed_quat_wxyz": list(self.executed_quat_wxyz),
            "gripper_open": self.gripper_open,
            "reward": self.reward,
            "status": self.status,
            "message": self.message,
            "clipped": self.clipped,
            "wall_s": self.wall_s,
        }


@dataclass(frozen=True, kw_only=True)
class EpisodeResult:
    task: str
    seed: int | None
    variation: int | None
    instruction: str
    success: bool
    outcome: str  # one of OUTCOMES
    reason: str  # a sentence for people
    steps: tuple[StepRecord, ...]
    decisions: tuple[Decision, ...] = field(repr=False)
    wall_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "seed": self.seed,
            "variation": self.variation,
            "instruction": self.instruction,
            "success": self.success,
            "outcome": self.outcome,
            "reason": self.reason,
            "steps": [s.to_dict() for s in self.steps],
            "decisions": [{"failure": d.failure, **d.trace.to_dict()} for d in self.decisions],
            "wall_s": self.wall_s,
        }

    def summary(self) -> str:
        head = f"{self.task} seed={self.seed} variation={self.variation}: {self.outcome} ({self.reason})"
        rows = [f"  {s.step:>2}  {s.skill or '-':<28} {list(s.action)}  {s.status}" for s in self.steps]
        return "\n".join(
            [
                head,
                f"  instruction: {self.instruction}",
                *rows,
                f"  {len(self.decisions)} decision(s), {self.wall_s:.1f} s",
            ]
        )


def run_episode(
    env: Any,
    predictor: Predictor,
    *,
    seed: int | None = None,
    variation: int | None = None,
    state: dict[str, Any] | None = None,
    started: tuple[Sequence[str], Any] | None = None,
    max_steps: int | None = None,
    requery_every: int | None = None,
    stop: threading.Event | None = None,
    on_step: Callable[[StepRecord, Any], None] | None = None,
    on_decision: Callable[[Decision], None] | None = None,
    on_stage: Callable[[str, int], None] | None = None,
) -> EpisodeResult:
    """Run one episode of ``env``'s task with ``predictor``.

    ``state`` resets to a stored initial state (the evaluation replays them); ``started`` is the
    (instruction variants, observation) of the reset its caller has just made for this episode
    (a front end that shows the instruction and the scene first), so the env is not reset
    again; ``stop`` ends the
    episode between steps and discards a decision that returns after it was set (outcome
    ``stopped``), and an env step that raises :class:`EpisodeStopped` ends it at once;
    ``on_step(record, observation)``, ``on_decision`` and ``on_stage(stage, step)`` (see
    :data:`STAGES`) stream progress (the dashboard's live view).
    """
    if requery_every is not None and requery_every < 1:
        raise DRError(
            f"requery_every must be >= 1 or None (re-query when the queue is empty), got {requery_every}"
        )
    t0 = time.perf_counter()
    task = env.task
    limit = max_steps if max_steps is not None else getattr(task, "max_steps", 25)
    if started is None:
        descriptions, obs = env.reset(seed=seed, variation=variation, state=state)
    elif state is not None:
        raise DRError("run_episode takes a stored state to reset to, or a started episode, not both")
    else:
        descriptions, obs = started
    instruction = descriptions[0] if descriptions else task.description
    if on_stage is not None:
        on_stage("reset", 0)
    codec = predictor.codec
    steps: list[StepRecord] = []
    decisions: list[Decision] = []
    queue: list[tuple[DiscreteAction, str]] = []
    since_query = 0

    def finish(success: bool, outcome: str, reason: str) -> EpisodeResult:
        return EpisodeResult(
            task=task.name,
            seed=seed,
            variation=variation,
            instruction=instruction,
            success=success,
            outcome=outcome,
            reason=reason,
            steps=tuple(steps),
            decisions=tuple(decisions),
            wall_s=time.perf_counter() - t0,
        )

    while len(steps) < limit:
        if stop is not None and stop.is_set():
            return finish(False, "stopped", f"stopped by the user after {len(steps)} step(s)")
        if not queue or (requery_every is not None and since_query >= requery_every):
            query = PredictorQuery(
                instruction=instruction,
                observation=obs,
                task=task,
                step=len(steps),
                executed=tuple(s.action for s in steps),
            )
            if on_stage is not None:
                on_stage("deciding", len(steps) + 1)
            decision = predictor.predict(query)
            decisions.append(decision)
            if stop is not None and stop.is_set():
                # Stop pressed while the predictor thought (its LLM request may have been
                # cancelled): nothing it proposed runs.
                return finish(False, "stopped", f"stopped by the user after {len(steps)} step(s)")
            if on_decision is not None:
                on_decision(decision)
            if not decision.actions:
                outcome = decision.failure or "parse_failure"
                return finish(
                    False, outcome, decision.trace.error or f"the predictor gave no action ({outcome})"
                )
            skills = list(decision.trace.skills) + [""] * len(decision.actions)
            queue = list(zip(decision.actions, skills, strict=False))
            since_query = 0
        action, skill = queue.pop(0)
        since_query += 1
        # The observation after this step is read by the next decision, or by a live view:
        # otherwise its camera images (most of a step's cost on a software renderer) are skipped.
        images = (
            on_step is not None or not queue or (requery_every is not None and since_query >= requery_every)
        )
        position, quat, grip = codec.decode(action)
        if on_stage is not None:
            on_stage("stepping", len(steps) + 1)
        ts = time.perf_counter()
        try:
            obs, reward, terminate = env.step((position, quat, grip), render=None if images else False)
        except EpisodeStopped:
            return finish(
                False,
                "stopped",
                f"stopped by the user during step {len(steps) + 1} ({len(steps)} step(s) done)",
            )
        except DRError as e:
            return finish(False, "env_error", f"step {len(steps) + 1}: {e}")
        info = getattr(env, "last_step_info", None)
        status = "ok" if info is None or info.ok else info.failure.value
        record = StepRecord(
            step=len(steps) + 1,
            decision=len(decisions) - 1,
            skill=skill,
            action=action,
            target_position=position,
            executed_position=tuple(obs.gripper_pose.position),
            executed_quat_wxyz=tuple(obs.gripper_pose.quat_wxyz),
            gripper_open=obs.gripper_open,
            reward=float(reward),
            status=status,
            message=info.message if info is not None else "",
            clipped=bool(info.clipped) if info is not None else False,
            wall_s=time.perf_counter() - ts,
        )
        steps.append(record)
        if on_step is not None:
            on_step(record, obs)
        if env.success():
            return finish(True, "success", f"task succeeded after {len(steps)} step(s)")
        if status != "ok":
            return finish(
                False, status, f"step {record.step} ({skill or list(action)}): {record.message or status}"
            )
        if terminate:
            return finish(False, "step_limit", "the env ended the episode")
    return finish(False, "step_limit", f"no success within {limit} steps")
