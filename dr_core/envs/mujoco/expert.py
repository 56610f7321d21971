"""Scripted waypoint experts: pick, place, push, press and turn as lists of end-effector targets.

Each waypoint is one env step (RLBench's MoveArmThenGripper): a move, or a gripper change at the
pose already reached, never both. That keeps one keyframe per waypoint in the recorded demo:
a move ends in a stop, a gripper change is a gripper-state change.

Heights come from the Panda's geometry: the ``end_effector`` site sits between the finger pads,
and the fingertips reach :data:`FINGERTIP_BELOW_SITE` below it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

FINGERTIP_BELOW_SITE = 0.05  # m from the site to the fingertips (pads span +0.02 .. -0.05)
MIN_GRASP_SITE_Z = 0.055  # fingertips 5 mm above the table
APPROACH_Z = 0.16  # site height above objects before descending
CARRY_Z = 0.24  # site height while carrying
PUSHER_HALF = 0.015  # half-extent of the closed fingers, used as a pusher
DOWN_WXYZ = (0.0, 1.0, 0.0, 0.0)  # fingers pointing down, opening along world y


def top_down(yaw: float = 0.0) -> tuple[float, float, float, float]:
    """Fingers down, rotated by ``yaw`` (rad) about world z: Rz(yaw) * DOWN, as wxyz."""
    c, s = math.cos(yaw / 2), math.sin(yaw / 2)
    # Rz(yaw) = (c, 0, 0, s); DOWN = (0, 1, 0, 0): product (0, c, s, 0).
    return (0.0, c, s, 0.0)


@dataclass(frozen=True, kw_only=True)
class Waypoint:
    """One expert step: an end-effector target and the gripper command."""

    position: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    gripper_open: bool
    note: str = ""

    def as_action(self) -> tuple[tuple[float, float, float], tuple[float, float, float, float], bool]:
        return (self.position, self.quat_wxyz, self.gripper_open)


class WaypointPlan:
    """Builds a waypoint list while tracking the current pose and gripper state."""

    def __init__(self, gripper_open: bool, yaw: float = 0.0):
        self.waypoints: list[Waypoint] = []
        self.gripper_open = gripper_open
        self.yaw = yaw
        self.position: tuple[float, float, float] | None = None

    def move(self, xyz: Sequence[float], note: str = "", yaw: float | None = None) -> WaypointPlan:
        if yaw is not None:
            self.yaw = yaw
        self.position = (float(xyz[0]), float(xyz[1]), float(xyz[2]))
        self.waypoints.append(
            Waypoint(
                position=self.position,
                quat_wxyz=top_down(self.yaw),
                gripper_open=self.gripper_open,
                note=note,
            )
        )
        return self

    def gripper(self, open_: bool, note: str = "") -> WaypointPlan:
        if self.position is None:
            raise ValueError("move before the first gripper change")
        if open_ == self.gripper_open:
            raise ValueError(f"gripper is already {'open' if open_ else 'closed'}")
        self.gripper_open = open_
        self.waypoints.append(
            Waypoint(position=self.position, quat_wxyz=top_down(self.yaw), gripper_open=open_, note=note)
        )
        return self

    # -- composite skills -------------------------------------------------------------------
    def pick(
        self, xy: Sequence[float], grasp_z: float, lift_z: float = CARRY_Z, yaw: float = 0.0
    ) -> WaypointPlan:
        """Above, down, close, lift."""
        x, y = xy[0], xy[1]
        self.move((x, y, max(grasp_z + 0.1, APPROACH_Z)), "approach", yaw=yaw)
        self.move((x, y, grasp_z), "descend")
        self.gripper(False, "grasp")
        return self.move((x, y, lift_z), "lift")

    def place(self, xy: Sequence[float], release_z: float, carry_z: float = CARRY_Z) -> WaypointPlan:
        """Over the target at carry height, down, open."""
        self.move((xy[0], xy[1], carry_z), "carry")
        self.move((xy[0], xy[1], release_z), "lower")
        return self.gripper(True, "release")

    def push(
        self, obj_xy: Sequence[float], obj_half: float, goal_xy: Sequence[float], push_z: float = 0.056
    ) -> WaypointPlan:
        """Closed fingers behind the object, down, push its centre onto ``goal_xy``."""
        o, g = np.asarray(obj_xy[:2], float), np.asarray(goal_xy[:2], float)
        d = (g - o) / max(np.linalg.norm(g - o), 1e-9)
        pre = o - d * (obj_half + PUSHER_HALF + 0.02)
        end = g - d * (obj_half + PUSHER_HALF - 0.002)
        self.move((pre[0], pre[1], APPROACH_Z), "approach")
        self.move((pre[0], pre[1], push_z), "descend")
        return self.move((end[0], end[1], push_z), "push")

    def press(self, xy: Sequence[float], top_z: float, depth: float) -> WaypointPlan:
        """Closed fingers above the button, then down by ``depth`` below its top."""
        self.move((xy[0], xy[1], top_z + FINGERTIP_BELOW_SITE + 0.08), "approach")
        return self.move((xy[0], xy[1], top_z - depth + FINGERTIP_BELOW_SITE), "press")


def grasp_site_z(top_z: float) -> float:
    """Site height for a top-down grasp of an object whose top is at ``top_z``."""
    return max(top_z - 0.005, MIN_GRASP_SITE_Z)
