"""Push tasks of the AGNOSTOS set: sweep dirt onto a dustpan, drag a cube onto a target.

Both push a small free item with the closed gripper (the broom and the stick of RLBench are
not simulated: the fingers are the tool), like ``slide_block_to_color_target``.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from dr_core.envs.mujoco import objects as O
from dr_core.envs.mujoco import props as P
from dr_core.envs.mujoco.expert import WaypointPlan
from dr_core.envs.mujoco.tasks.base import Task, inside_xy, sample_layout


def flat_target(name: str, half: float, colour: str, lip: bool = False) -> O.ObjectSpec:
    """A flat, non-colliding target square (a dustpan has a low back lip, drawn only)."""
    g = P.box_geom(
        f"{name}_geom", (half, half, 0.0008), (0, 0, 0.0008), colour, 'contype="0" conaffinity="0"'
    )
    if lip:
        g += P.box_geom(
            f"{name}_lip", (0.004, half, 0.01), (half, 0, 0.01), colour, 'contype="0" conaffinity="0"'
        )
    return P.fixed(name, g)


class _PushTo(Task):
    """Push ``item`` onto one of the targets; subclasses set names, sizes and directions."""

    initial_gripper_open = False
    item: ClassVar[str] = "dirt"
    item_half: ClassVar[float] = 0.016
    targets: ClassVar[tuple[tuple[str, float, str], ...]] = ()  # (name, half, colour)
    directions: ClassVar[tuple[tuple[float, float], ...]] = ((1, 0), (-1, 0), (0, 1), (0, -1))
    phrasings: ClassVar[tuple[str, ...]] = ()
    lip: ClassVar[bool] = False

    def object_specs(self):
        h = self.item_half
        return [
            P.item(self.item, "box", (h, h, h), "brown", 0.03),
            *(flat_target(n, s, c, self.lip) for n, s, c in self.targets),
        ]

    def variation_count(self):
        return len(self.targets)

    def goal(self, variation: int) -> str:
        return self.targets[variation % len(self.targets)][0]

    def init_episode(self, sim, rng, variation):
        chosen = self.goal(variation)
        for _ in range(200):
            start = sample_layout(rng, [0.04], region_x=(0.42, 0.56), region_y=(-0.14, 0.14))[0]
            d = np.array(self.directions[rng.integers(len(self.directions))], dtype=float)
            goal = start + d * rng.uniform(0.11, 0.14)
            if 0.36 <= goal[0] <= 0.62 and abs(goal[1]) <= 0.22:
                break
        sim.place_free(self.item, (*start, self.item_half))
        fixed = [(*start, 0.08), (*goal, 0.1), (*(start - d * 0.06), 0.04)]
        for name, _, _ in self.targets:
            if name == chosen:
                sim.place_fixed(name, (*goal, 0.0))
            else:
                other = sample_layout(rng, [0.06], fixed=fixed)[0]
                fixed.append((*other, 0.07))
                sim.place_fixed(name, (*other, 0.0))
        words = chosen.replace("_", " ")
        return [t.format(target=words) for t in self.phrasings]

    def success(self, sim, variation, task_vars):
        name = self.goal(variation)
        half = dict((n, s) for n, s, _ in self.targets)[name]
        p = sim.body_pos(self.item)
        return inside_xy(p, sim.body_pos(name), half - 0.01) and p[2] < 0.05

    def expert(self, sim, variation):
        return (
            WaypointPlan(False)
            .push(sim.body_pos(self.item)[:2], self.item_half, sim.body_pos(self.goal(variation))[:2])
            .waypoints
        )


class SweepToDustpanOfSize(_PushTo):
    name = "sweep_to_dustpan_of_size"
    description = "sweep the dirt onto the tall or the short dustpan (the fingers sweep; no broom)"
    targets = (("tall_dustpan", 0.05, "grey"), ("short_dustpan", 0.036, "dark"))
    lip = True
    phrasings = (
        "sweep dirt to the {target}",
        "sweep the dirt onto the {target}",
        "brush the dirt into the {target}",
    )


class ReachAndDrag(_PushTo):
    name = "reach_and_drag"
    description = "drag the cube back toward the robot onto the target of the named colour (no stick)"
    item = "cube"
    item_half = 0.02
    targets = (
        ("red_target", O.TARGET_HALF, "red"),
        ("green_target", O.TARGET_HALF, "green"),
        ("blue_target", O.TARGET_HALF, "blue"),
    )
    directions = ((-1, 0),)
    phrasings = (
        "use the stick to drag the cube onto the {target}",
        "drag the cube onto the {target}",
        "pull the cube back onto the {target}",
    )
