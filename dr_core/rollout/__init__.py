"""Closed-loop rollouts: predicted actions executed in an env, with a per-step record."""

from dr_core.rollout.runner import OUTCOMES, STAGES, EpisodeResult, EpisodeStopped, StepRecord, run_episode
from dr_core.rollout.trajectory import RecordedTrajectory, TrajectoryError, TrajectoryRecorder

__all__ = [
    "OUTCOMES",
    "STAGES",
    "EpisodeResult",
    "EpisodeStopped",
    "RecordedTrajectory",
    "StepRecord",
    "TrajectoryError",
    "TrajectoryRecorder",
    "run_episode",
]
