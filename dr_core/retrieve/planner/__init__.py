"""The planning agent: instruction + scene state -> predicted skill sequence S_hat."""

from dr_core.retrieve.planner.agent import (
    GraspRule,
    Plan,
    PlanningAgent,
    PlanningError,
    SceneState,
    system_prompt,
    user_prompt,
)
from dr_core.retrieve.planner.examples import PlanExample, PlanExampleIndex

__all__ = [
    "GraspRule",
    "Plan",
    "PlanExample",
    "PlanExampleIndex",
    "PlanningAgent",
    "PlanningError",
    "SceneState",
    "system_prompt",
    "user_prompt",
]
