"""Typed records of the demonstration library.

Conventions (kept everywhere inside dr_core):
- positions in metres, world frame;
- quaternions are ``quat_wxyz`` (MuJoCo and viser order); adapters convert at the edge
  (RLBench uses xyzw, the xArm SDK uses mm and roll/pitch/yaw);
- ``gripper_open`` is a bool, True = open.

A demo with K segments has K+1 keyframes: ``keyframes[0]`` is the episode's first frame (the
paper's o_0) and carries no action; segment k runs from ``keyframes[k-1]`` to ``keyframes[k]``
and its action a_k and skill label s_k are stored on ``keyframes[k]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.decompose.skills.labels import SkillLabel
from dr_core.exceptions import ActionError, LibraryError

Vec3 = tuple[float, float, float]
QuatWXYZ = tuple[float, float, float, float]
DiscreteAction = tuple[int, int, int, int, int, int, int]

# An image is held in memory (H x W x 3 uint8) or referenced by a file path that the library
# store resolves; demos of a large library keep paths so they stay cheap to load.
ImageRef = np.ndarray | Path


def _vec(values: Any, n: int, name: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != n:
        raise ActionError(f"{name} must have {n} values, got {len(out)}: {out!r}")
    if not all(math.isfinite(v) for v in out):
        raise ActionError(f"{name} must be finite, got {out!r}")
    return out


def normalize_quat_wxyz(quat_wxyz: Any) -> QuatWXYZ:
    """Return the unit quaternion with w >= 0 (q and -q are the same rotation)."""
    q = np.asarray(quat_wxyz, dtype=float)
    if q.shape != (4,):
        raise ActionError(f"quat_wxyz must have 4 values (w, x, y, z), got shape {q.shape}")
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n < 1e-9:
        raise ActionError(f"quat_wxyz must be a non-zero finite quaternion, got {q.tolist()}")
    q = q / n
    if q[0] < 0:
        q = -q
    return tuple(float(v) for v in q)  # type: ignore[return-value]


@dataclass(frozen=True, kw_only=True)
class Pose:
    """A rigid pose: position (m) and orientation ``quat_wxyz``."""

    position: Vec3
    quat_wxyz: QuatWXYZ = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec(self.position, 3, "position"))
        object.__setattr__(self, "quat_wxyz", normalize_quat_wxyz(self.quat_wxyz))

    def to_dict(self) -> dict[str, Any]:
        return {"position": list(self.position), "quat_wxyz": list(self.quat_wxyz)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Pose:
        return cls(position=d["position"], quat_wxyz=d.get("quat_wxyz", (1.0, 0.0, 0.0, 0.0)))


@dataclass(frozen=True, kw_only=True)
class ObjectState:
    """One named object of the scene state: its position, and orientation where known."""

    position: Vec3
    quat_wxyz: QuatWXYZ | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec(self.position, 3, "position"))
        if self.quat_wxyz is not None:
            object.__setattr__(self, "quat_wxyz", normalize_quat_wxyz(self.quat_wxyz))

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"position": list(self.position)}
        if self.quat_wxyz is not None:
            d["quat_wxyz"] = list(self.quat_wxyz)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ObjectState:
        return cls(position=d["position"], quat_wxyz=d.get("quat_wxyz"))


@dataclass(frozen=True, kw_only=True)
class Action:
    """An end-effector target: the continuous pose plus its 7-int discrete form.

    ``discrete`` is ``[ix, iy, iz, iroll, ipitch, iyaw, gripper]`` as produced by
    :class:`dr_core.actions.ActionCodec`; use ``ActionCodec.encode_action`` to build one so the
    two forms agree.
    """

    position: Vec3
    quat_wxyz: QuatWXYZ
    gripper_open: bool
    discrete: DiscreteAction

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec(self.position, 3, "position"))
        object.__setattr__(self, "quat_wxyz", normalize_quat_wxyz(self.quat_wxyz))
        object.__setattr__(self, "gripper_open", bool(self.gripper_open))
        disc = tuple(int(v) for v in self.discrete)
        if len(disc) != 7:
            raise ActionError(f"a discrete action has 7 ints, got {len(disc)}: {disc!r}")
        object.__setattr__(self, "discrete", disc)

    def to_dict(self) -> dict[str, Any]:
        return {
            "position": list(self.position),
            "quat_wxyz": list(self.quat_wxyz),
            "gripper_open": self.gripper_open,
            "discrete": list(self.discrete),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Action:
        return cls(
            position=d["position"],
            quat_wxyz=d["quat_wxyz"],
            gripper_open=d["gripper_open"],
            discrete=d["discrete"],
        )


@dataclass(frozen=True, kw_only=True)
class Keyframe:
    """One keyframe of a demo: what the robot saw and where it was at dense frame ``frame``."""

    frame: int
    gripper_pose: Pose
    gripper_open: bool
    joint_positions: tuple[float, ...] = ()
    scene: Mapping[str, ObjectState] = field(default_factory=dict)
    # Camera name -> image. Not part of equality: two keyframes are the same record whatever
    # copy of the pixels they hold.
    images: Mapping[str, ImageRef] = field(default_factory=dict, compare=False)
    action: Action | None = None
    label: SkillLabel | None = None

    def __post_init__(self) -> None:
        if self.frame < 0:
            raise LibraryError(f"keyframe frame index must be >= 0, got {self.frame}")
        object.__setattr__(self, "gripper_open", bool(self.gripper_open))
        object.__setattr__(self, "joint_positions", tuple(float(v) for v in self.joint_positions))

    def with_label(self, label: SkillLabel | None) -> Keyframe:
        return replace(self, label=label)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict; in-memory images are left out (the store writes them as files)."""
        return {
            "frame": self.frame,
            "gripper_pose": self.gripper_pose.to_dict(),
            "gripper_open": self.gripper_open,
            "joint_positions": list(self.joint_positions),
            "scene": {name: s.to_dict() for name, s in sorted(self.scene.items())},
            "images": {cam: str(ref) for cam, ref in self.images.items() if isinstance(ref, Path)},
            "action": self.action.to_dict() if self.action else None,
            "label": self.label.to_dict() if self.label else None,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], image_root: Path | None = None) -> Keyframe:
        root = image_root or Path()
        return cls(
            frame=int(d["frame"]),
            gripper_pose=Pose.from_dict(d["gripper_pose"]),
            gripper_open=d["gripper_open"],
            joint_positions=d.get("joint_positions", ()),
            scene={k: ObjectState.from_dict(v) for k, v in d.get("scene", {}).items()},
            images={cam: root / p for cam, p in d.get("images", {}).items()},
            action=Action.from_dict(d["action"]) if d.get("action") else None,
            label=SkillLabel.from_dict(d["label"]) if d.get("label") else None,
        )


@dataclass(frozen=True, kw_only=True)
class Demo:
    """One demonstration: instruction plus keyframes o_0..o_K (see the module docstring)."""

    id: str
    task: str
    variation: int
    instruction: str
    keyframes: tuple[Keyframe, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "keyframes", tuple(self.keyframes))
        if not self.id:
            raise LibraryError("a demo needs a non-empty id")
        if not self.keyframes:
            raise LibraryError(f"demo {self.id!r} has no keyframes; it needs at least o_0")
        frames = [k.frame for k in self.keyframes]
        if frames != sorted(set(frames)):
            raise LibraryError(f"demo {self.id!r}: keyframe frames must be strictly increasing, got {frames}")

    @property
    def num_segments(self) -> int:
        """K, the number of (skill, action) segments."""
        return len(self.keyframes) - 1

    @property
    def segments(self) -> tuple[Keyframe, ...]:
        """keyframes[1:], each holding the action and label of the segment that ends there."""
        return self.keyframes[1:]

    @property
    def skills(self) -> tuple[SkillLabel | None, ...]:
        """The skill labels s_1..s_K (None where a segment is not labelled yet)."""
        return tuple(k.label for k in self.segments)

    @property
    def actions(self) -> tuple[Action | None, ...]:
        return tuple(k.action for k in self.segments)

    @property
    def gripper_open(self) -> tuple[bool, ...]:
        """Gripper state at o_0..o_K, the input of the gripper constraints."""
        return tuple(k.gripper_open for k in self.keyframes)

    @property
    def is_labelled(self) -> bool:
        return all(s is not None for s in self.skills)

    def with_labels(self, labels: tuple[SkillLabel | None, ...] | list[SkillLabel | None]) -> Demo:
        """A copy with s_1..s_K replaced; ``labels`` must have one entry per segment."""
        if len(labels) != self.num_segments:
            raise LibraryError(f"demo {self.id!r} has {self.num_segments} segments, got {len(labels)} labels")
        kfs = (self.keyframes[0],) + tuple(
            k.with_label(lab) for k, lab in zip(self.segments, labels, strict=True)
        )
        return replace(self, keyframes=kfs)

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "task": self.task,
            "variation": self.variation,
            "instruction": self.instruction,
            "keyframes": [k.to_dict() for k in self.keyframes],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], image_root: Path | None = None) -> Demo:
        try:
            return cls(
                id=str(d["id"]),
                task=str(d["task"]),
                variation=int(d.get("variation", 0)),
                instruction=str(d["instruction"]),
                keyframes=tuple(Keyframe.from_dict(k, image_root) for k in d["keyframes"]),
            )
        except KeyError as e:
            raise LibraryError(
                f"demo record is missing field {e.args[0]!r}; a demo needs "
                "id, task, instruction and keyframes"
            ) from None
        except LibraryError:
            raise
        except (TypeError, ValueError, AttributeError) as e:
            # A hand-edited or damaged record (a list where a table belongs, text for a number).
            raise LibraryError(
                f"demo record {str(d.get('id', '?'))[:80] if isinstance(d, Mapping) else '?'!r} is malformed "
                f"({type(e).__name__}: {str(e)[:200]}); a demo needs id, task, instruction and keyframes, "
                "each keyframe frame, gripper_pose {position, quat_wxyz} and gripper_open"
            ) from None
