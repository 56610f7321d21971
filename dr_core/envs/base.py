"""The environment interface shared by the embedded MuJoCo suite and the RLBench adapter.

It mirrors RLBench so one rollout runner serves both: ``reset(seed, variation) ->
(descriptions, obs)``, ``step(action) -> (obs, reward, terminate)``, ``success()`` and
``get_demos(n, seed)``. Actions are absolute end-effector targets ``(position, quat_wxyz,
gripper_open)``; the outcome of the last step (failure reason, workspace clip) is in
``env.last_step_info``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

from dr_core.data.records import Action, Demo, Keyframe, ObjectState, Pose, Vec3
from dr_core.exceptions import ActionError

Split = Literal["seen", "unseen"]


@dataclass(frozen=True, kw_only=True)
class TaskInfo:
    """What the registry knows about a task, without building its scene."""

    name: str
    split: Split
    level: int | None  # None for seen tasks; 1 or 2 for unseen ones (AGNOSTOS levels), 3 compositional
    description: str
    objects: tuple[str, ...]  # every named object of the scene state
    movable_objects: tuple[str, ...]  # the graspable ones (Grasp/Release need these)
    variation_count: int
    rlbench_name: str | None = None  # the RLBench counterpart, where one exists
    max_steps: int = 25
    initial_gripper_open: bool = True

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "split": self.split,
            "level": self.level,
            "description": self.description,
            "objects": list(self.objects),
            "movable_objects": list(self.movable_objects),
            "variation_count": self.variation_count,
            "rlbench_name": self.rlbench_name,
            "max_steps": self.max_steps,
            "initial_gripper_open": self.initial_gripper_open,
        }


@dataclass(frozen=True, kw_only=True)
class CameraObs:
    """One camera's images: RGB (H, W, 3) uint8, depth (H, W) metres, segmentation (H, W)
    int32 indices into ``Observation.segmentation_names``."""

    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    segmentation: np.ndarray | None = None


@dataclass(frozen=True, kw_only=True)
class Observation:
    """What the robot observes after a reset or a step (RLBench's Observation, typed)."""

    gripper_pose: Pose
    gripper_open: bool
    joint_positions: tuple[float, ...]
    joint_velocities: tuple[float, ...]
    objects: Mapping[str, ObjectState]  # the scene state: named object poses
    cameras: Mapping[str, CameraObs] = field(default_factory=dict, compare=False)
    segmentation_names: tuple[str, ...] = ()  # index -> name; 0 is "background"
    misc: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def rgb(self, camera: str) -> np.ndarray:
        """The RGB image of ``camera``; the error lists the rendered cameras."""
        cam = self.cameras.get(camera)
        if cam is None or cam.rgb is None:
            raise KeyError(f"no RGB image for camera {camera!r}; rendered: {sorted(self.cameras) or 'none'}")
        return cam.rgb

    def mask(self, camera: str, name: str) -> np.ndarray:
        """Boolean mask of object ``name`` in ``camera``'s segmentation."""
        cam = self.cameras.get(camera)
        if cam is None or cam.segmentation is None:
            raise KeyError(f"no segmentation for camera {camera!r}; rendered: {sorted(self.cameras)}")
        if name not in self.segmentation_names:
            raise KeyError(f"unknown object {name!r}; segmented: {', '.join(self.segmentation_names)}")
        return cam.segmentation == self.segmentation_names.index(name)

    def to_keyframe(
        self,
        frame: int,
        action: Action | None = None,
        cameras: Sequence[str] = ("front",),
    ) -> Keyframe:
        """A :class:`Keyframe` record of this observation (images of ``cameras`` kept in memory)."""
        images = {
            c: self.cameras[c].rgb for c in cameras if c in self.cameras and self.cameras[c].rgb is not None
        }
        return Keyframe(
            frame=frame,
            gripper_pose=self.gripper_pose,
            gripper_open=self.gripper_open,
            joint_positions=self.joint_positions,
            scene=dict(self.objects),
            images=images,  # type: ignore[arg-type]
            action=action,
        )


class FailureReason(StrEnum):
    """Why a step did not reach its target."""

    UNREACHABLE = "unreachable"  # IK found no joint configuration for the pose or the path
    COLLISION = "collision"  # the target configuration puts the robot into fixed geometry
    BLOCKED = "blocked"  # the arm did not settle at the target (something stopped it)
    INVALID_ACTION = "invalid_action"


@dataclass(frozen=True, kw_only=True)
class StepInfo:
    """The outcome of one ``step``: did the arm get there, was the target clipped, how long."""

    ok: bool
    failure: FailureReason | None = None
    message: str = ""
    requested_position: Vec3 | None = None
    executed_position: Vec3 | None = None
    clipped: bool = False
    position_error_m: float = 0.0
    rotation_error_deg: float = 0.0
    sim_time_s: float = 0.0
    ik_solver: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "failure": self.failure.value if self.failure else None,
            "message": self.message,
            "requested_position": list(self.requested_position) if self.requested_position else None,
            "executed_position": list(self.executed_position) if self.executed_position else None,
            "clipped": self.clipped,
            "position_error_m": self.position_error_m,
            "rotation_error_deg": self.rotation_error_deg,
            "sim_time_s": self.sim_time_s,
            "ik_solver": self.ik_solver,
        }


ActionLike = Action | tuple[Sequence[float], Sequence[float], bool] | Sequence[Any]


def as_target(action: ActionLike) -> tuple[np.ndarray, np.ndarray, bool]:
    """Accept an :class:`Action` or a ``(position, quat_wxyz, gripper_open)`` triple."""
    if isinstance(action, Action):
        return np.array(action.position), np.array(action.quat_wxyz), action.gripper_open
    try:
        pos, quat, grip = action  # type: ignore[misc]
        p = np.asarray(pos, dtype=float).reshape(-1)
        q = np.asarray(quat, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ActionError(
            "an env action is an Action record or a (position[3], quat_wxyz[4], gripper_open) triple, "
            f"got {action!r}"
        ) from None
    if p.shape != (3,) or q.shape != (4,) or not np.all(np.isfinite(p)) or not np.all(np.isfinite(q)):
        raise ActionError(
            f"position must be 3 finite numbers and quat_wxyz 4, got {p.tolist()} and {q.tolist()}"
        )
    if np.linalg.norm(q) < 1e-9:
        raise ActionError(f"quat_wxyz must be non-zero, got {q.tolist()}")
    return p, q / np.linalg.norm(q), bool(grip)


@runtime_checkable
class Env(Protocol):
    """An RLBench-like task environment."""

    task: TaskInfo
    last_step_info: StepInfo | None

    def reset(
        self, seed: int | None = None, variation: int | None = None, state: Mapping[str, Any] | None = None
    ) -> tuple[list[str], Observation]: ...

    def step(self, action: ActionLike, *, render: bool | None = None) -> tuple[Observation, float, bool]:
        """Execute ``action``; ``render=False`` leaves the observation's images out (where the
        env can: a caller that will not read them), None renders as the env is set to."""
        ...

    def success(self) -> bool: ...

    def get_demos(self, n: int, seed: int = 0) -> list[Demo]: ...

    def get_state(self) -> dict[str, Any]: ...

    def close(self) -> None: ...
