"""Closed-loop rollouts: predicted actions executed in an env, with a per-step record."""

from dr_core.rollout.runner import OUTCOMES, EpisodeResult, StepRecord, run_episode
from dr_core.rollout.trajectory import RecordedTrajectory, TrajectoryError, TrajectoryRecorder

__all__ = [
    "OUTCOMES",
    "EpisodeResult",
    "RecordedTrajectory",
    "StepRecord",
    "TrajectoryError",
    "TrajectoryRecorder",
    "run_episode",
]
