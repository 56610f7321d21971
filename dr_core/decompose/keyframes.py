"""Keyframe discovery: the ARM / PerAct heuristic used by RoboPrompt and X-ICM.

A dense frame i (i > 0) is a keyframe when
  1. the gripper state changes (i is the first frame with the new state), or
  2. i is the last frame, or
  3. the robot has stopped: every |joint velocity| <= ``stop_atol``, the stop buffer has run out,
     i is not the second-to-last frame, and the gripper state is the same at i-2, i-1, i, i+1.
A stopped frame re-arms the buffer to ``stop_buffer`` frames, so one stop gives one keyframe.
Finally, if the last two keyframes are adjacent frames, the second-to-last is dropped.

Unlike the original, frames before the episode start are not read by wrapping around to the
episode's end (``demo[i - 2]`` at i = 1 is the last frame there): indices are clamped to 0, i.e.
the gripper is taken to have been in its first state before the episode began.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dr_core.exceptions import KeyframeError


def _as_open(gripper_open: Sequence[float] | np.ndarray) -> np.ndarray:
    g = np.asarray(gripper_open)
    if g.dtype == bool:
        return g
    # RLBench reports an open amount; more than half open counts as open.
    return g.astype(float) > 0.5


def discover_keyframes(
    gripper_open: Sequence[float] | np.ndarray,
    joint_velocities: Sequence[Sequence[float]] | np.ndarray,
    stop_atol: float = 0.1,
    stop_buffer: int = 4,
) -> list[int]:
    """Dense frame indices of the keyframes of one demo (frame 0 is never one).

    Args:
        gripper_open: (T,) bools, or open amounts in [0, 1] (> 0.5 is open).
        joint_velocities: (T, J) joint velocities.
        stop_atol: a frame is still when every |velocity| <= stop_atol.
        stop_buffer: frames to wait after a stop before another stop can count.
    """
    g = _as_open(gripper_open).reshape(-1)
    v = np.asarray(joint_velocities, dtype=float)
    if v.ndim == 1:
        v = v[:, None]
    n = len(g)
    if v.ndim != 2 or len(v) != n:
        raise KeyframeError(
            f"gripper_open has {n} frames but joint_velocities has shape {v.shape}; "
            "expected (T,) and (T, num_joints) with the same T"
        )
    if stop_atol < 0 or stop_buffer < 0:
        raise KeyframeError(f"stop_atol and stop_buffer must be >= 0, got {stop_atol}, {stop_buffer}")
    if n == 0:
        return []

    still = np.all(np.abs(v) <= stop_atol, axis=1)
    # gripper_steady[i]: same state at i-2, i-1, i, i+1 (indices below 0 clamp to 0).
    before1 = g[np.maximum(np.arange(n) - 1, 0)]
    before2 = g[np.maximum(np.arange(n) - 2, 0)]
    after1 = g[np.minimum(np.arange(n) + 1, n - 1)]
    gripper_steady = (g == before1) & (g == after1) & (before1 == before2)

    keyframes: list[int] = []
    buffer = 0
    for i in range(n):
        # i < n - 2 rules out both the second-to-last frame and the last (which has no i+1).
        stopped = bool(buffer <= 0 and still[i] and i < n - 2 and gripper_steady[i])
        buffer = stop_buffer if stopped else buffer - 1
        if i != 0 and (g[i] != g[i - 1] or i == n - 1 or stopped):
            keyframes.append(i)
    if len(keyframes) > 1 and keyframes[-1] - 1 == keyframes[-2]:
        keyframes.pop(-2)
    return keyframes
