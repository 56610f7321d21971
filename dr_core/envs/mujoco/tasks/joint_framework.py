"""Tasks on one fixture's joint: a fixed body (a cabinet, a door, a lamp, a tap) placed at a
uniform spot of its region, its joint set at reset, and success read off the joint's value.

A :class:`JointTask` declares the fixture, the joint, the region, the joint's start (a value
or a range drawn uniformly) and the threshold the joint must pass; its subclasses add the
expert's motion and override only what differs (instructions per variation, latched success).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from dr_core.envs.exceptions import EnvError
from dr_core.envs.mujoco.expert import Waypoint, WaypointPlan
from dr_core.envs.mujoco.tasks.base import Task

Region = tuple[tuple[float, float], tuple[float, float]]  # (x0, x1), (y0, y1)


class JointTask(Task):
    """A fixture with one joint; subclasses set ``fixture``, ``joint`` (attributes or
    properties), ``region``, ``start``, one of ``done_below`` / ``done_above``, and the expert."""

    fixture: str
    joint: str
    region: ClassVar[Region]
    start: ClassVar[float | tuple[float, float]] = 0.0
    done_below: ClassVar[float | None] = None
    done_above: ClassVar[float | None] = None
    phrasings: ClassVar[tuple[str, ...]] = ()

    def variation_count(self) -> int:
        return 1

    def place(self, sim: Any, rng: np.random.Generator) -> np.ndarray:
        """Place the fixture (x, then y drawn), then set its joint (drawn after, if a range);
        returns the fixture's position."""
        (x0, x1), (y0, y1) = self.region
        p = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), 0.0])
        sim.place_fixed(self.fixture, p)
        start = rng.uniform(*self.start) if isinstance(self.start, tuple) else self.start
        sim.set_joint_value(self.joint, start)
        return p

    def describe(self, variation: int) -> list[str]:
        return list(self.phrasings)

    def init_episode(self, sim, rng, variation):
        self.place(sim, rng)
        return self.describe(variation)

    def success(self, sim, variation, task_vars):
        q = sim.joint_value(self.joint)
        if self.done_below is not None:
            return q < self.done_below
        if self.done_above is not None:
            return q > self.done_above
        raise EnvError(f"{type(self).__name__} sets neither done_below nor done_above (or overrides success)")


def grasp_and_turn(xy: Sequence[float], z: float, approach_z: float, yaw: float) -> list[Waypoint]:
    """The expert of a knob or tap: approach above it, descend, grasp, turn to ``yaw``, let go."""
    plan = WaypointPlan(True)
    plan.move((xy[0], xy[1], approach_z), "approach", yaw=0.0)
    plan.move((xy[0], xy[1], z), "descend")
    plan.gripper(False, "grasp")
    plan.move((xy[0], xy[1], z), "turn", yaw=yaw)
    return plan.gripper(True, "release").waypoints


__all__ = ["JointTask", "Region", "grasp_and_turn"]
