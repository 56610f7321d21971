"""Pick, place, stack and push tasks with blocks, cups, a plate, a bin and coloured targets."""

from __future__ import annotations

import itertools
from typing import Any, ClassVar

import numpy as np

from dr_core.envs.mujoco import objects as O
from dr_core.envs.mujoco.expert import CARRY_Z, Waypoint, WaypointPlan, grasp_site_z
from dr_core.envs.mujoco.tasks.base import Task, inside_xy, resting_on, sample_layout

BLOCK_R, CUP_R = 0.035, 0.035  # footprint radii for layout (object + finger clearance)


def _half(kind: str) -> float:
    return O.BLOCK_HALF if kind == "block" else O.CUP_HEIGHT / 2


def _held_offset(kind: str) -> float:
    """Site height above the held object's bottom, for the grasp the experts use."""
    top = 2 * _half(kind)
    return grasp_site_z(top)


def _pick(plan: WaypointPlan, sim: Any, name: str, kind: str, lift_z: float = CARRY_Z) -> WaypointPlan:
    p = sim.body_pos(name)
    return plan.pick(p[:2], grasp_site_z(p[2] + _half(kind)), lift_z=lift_z)


def _place_on(
    plan: WaypointPlan, kind: str, xy: Any, surface_z: float, carry_z: float = CARRY_Z
) -> WaypointPlan:
    return plan.place(xy, surface_z + 0.008 + _held_offset(kind), carry_z=carry_z)


class _ColourTask(Task):
    """Tasks on coloured blocks or cups; the instruction fills ``phrasings`` from :meth:`words`."""

    colours: tuple[str, ...] = ("red", "green", "blue")
    kind = "block"
    phrasings: ClassVar[tuple[str, ...]] = ()

    def item(self, variation: int) -> str:
        return f"{self.colours[variation % len(self.colours)]}_{self.kind}"

    def words(self, variation: int) -> dict[str, str]:
        """The fields the phrasings name (by default the variation's item)."""
        return {"item": self.item(variation).replace("_", " ")}

    def describe(self, variation: int) -> list[str]:
        return [t.format(**self.words(variation)) for t in self.phrasings]

    def item_specs(self) -> list[O.ObjectSpec]:
        make = O.block if self.kind == "block" else O.cup
        return [make(c) for c in self.colours]

    def variation_count(self) -> int:
        return len(self.colours)


class PickAndLift(_ColourTask):
    name = "pick_and_lift"
    split = "seen"
    rlbench_name = "pick_and_lift"
    description = "pick up the named block and lift it"
    phrasings = ("pick up the {item} and lift it", "lift the {item}", "grasp the {item} and raise it up")

    def object_specs(self):
        return self.item_specs()

    def init_episode(self, sim, rng, variation):
        for spec, xy in zip(
            self.item_specs(), sample_layout(rng, [BLOCK_R] * len(self.colours)), strict=True
        ):
            sim.place_free(spec.name, (*xy, _half(self.kind)), yaw=0.0)
        return self.describe(variation)

    def success(self, sim, variation, task_vars):
        name = self.item(variation)
        return bool(sim.body_pos(name)[2] > 0.12 and sim.touching_fingers(name))

    def expert(self, sim, variation) -> list[Waypoint]:
        return _pick(WaypointPlan(True), sim, self.item(variation), self.kind).waypoints


class PickUpCup(PickAndLift):
    name = "pick_up_cup"
    split = "unseen"
    level = 1
    rlbench_name = "pick_up_cup"
    description = "pick up the named cup (a novel object for the seen pick_and_lift skill)"
    kind = "cup"
    colours = ("red", "blue")

    def success(self, sim, variation, task_vars):
        name = self.item(variation)
        return bool(sim.body_pos(name)[2] > 0.14 and sim.touching_fingers(name))


class _PutIn(_ColourTask):
    """Put the named item into / onto a fixed receptacle."""

    colours = ("red", "green")
    receptacle = "bin"
    phrasings = (
        "put the {item} {prep} the {receptacle}",
        "place the {item} {prep} the {receptacle}",
        "move the {item} {onto} the {receptacle}",
    )

    def receptacle_spec(self) -> O.ObjectSpec:
        return O.bin_() if self.receptacle == "bin" else O.plate()

    def object_specs(self):
        return [*self.item_specs(), self.receptacle_spec()]

    def init_episode(self, sim, rng, variation):
        r_rec = O.BIN_HALF * 1.42 if self.receptacle == "bin" else O.PLATE_RADIUS + 0.01
        xy = sample_layout(rng, [r_rec] + [BLOCK_R] * len(self.colours))
        sim.place_fixed(self.receptacle, (*xy[0], 0.0))
        for spec, p in zip(self.item_specs(), xy[1:], strict=True):
            sim.place_free(spec.name, (*p, _half(self.kind)))
        return self.describe(variation)

    def words(self, variation):
        into = self.receptacle == "bin"
        return {
            **super().words(variation),
            "prep": "in" if into else "on",
            "onto": "into" if into else "onto",
            "receptacle": self.receptacle,
        }

    def surface_z(self) -> float:
        return 0.01 if self.receptacle == "bin" else O.PLATE_HEIGHT

    def success(self, sim, variation, task_vars):
        name = self.item(variation)
        p, c = sim.body_pos(name), sim.body_pos(self.receptacle)
        half = O.BIN_HALF - 0.01 if self.receptacle == "bin" else O.PLATE_RADIUS - 0.02
        return inside_xy(p, c, half) and resting_on(sim, name, _half(self.kind), self.surface_z(), tol=0.015)

    def expert(self, sim, variation):
        plan = _pick(WaypointPlan(True), sim, self.item(variation), self.kind, lift_z=self.carry_z())
        return _place_on(
            plan, self.kind, sim.body_pos(self.receptacle)[:2], self.surface_z(), self.carry_z()
        ).waypoints

    def carry_z(self) -> float:
        return CARRY_Z + (0.03 if self.kind == "cup" else 0.0)


class PutBlockInBin(_PutIn):
    name = "put_block_in_bin"
    split = "seen"
    rlbench_name = None
    description = "put the named block into the bin"


class PutBlockOnPlate(_PutIn):
    name = "put_block_on_plate"
    split = "unseen"
    level = 1
    description = "put the named block on the plate (novel goal for the seen place skill)"
    receptacle = "plate"


class PutCupInBin(_PutIn):
    name = "put_cup_in_bin"
    split = "unseen"
    level = 1
    description = "put the named cup into the bin (novel object)"
    kind = "cup"
    colours = ("red", "blue")


class PutTwoBlocksInBin(_PutIn):
    name = "put_two_blocks_in_bin"
    split = "unseen"
    level = 2
    description = "put both blocks into the bin, in the given order (a composition)"
    phrasings = (
        "put the {first} and then the {second} in the bin",
        "drop the {first} into the bin, then the {second}",
        "first put the {first} in the bin, then the {second}",
    )

    def variation_count(self):
        return 2

    def order(self, variation: int) -> tuple[str, str]:
        a, b = (f"{c}_block" for c in self.colours)
        return (a, b) if variation % 2 == 0 else (b, a)

    def words(self, variation):
        first, second = (n.replace("_", " ") for n in self.order(variation))
        return {"first": first, "second": second}

    def success(self, sim, variation, task_vars):
        c = sim.body_pos("bin")
        return all(
            inside_xy(sim.body_pos(n), c, O.BIN_HALF - 0.01)
            and sim.body_pos(n)[2] < O.BIN_WALL_HEIGHT
            and not sim.touching_fingers(n)
            for n in self.order(variation)
        )

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        for i, name in enumerate(self.order(variation)):
            _pick(plan, sim, name, "block")
            # The second block lands on the first or beside it: release higher.
            target = sim.body_pos("bin")[:2] + np.array([0.03 if i == 0 else -0.03, 0.0])
            _place_on(plan, "block", target, 0.01 + 0.01 * i)
            if i == 0:  # out of the bin before heading for the second block
                plan.move((target[0], target[1], CARRY_Z), "retreat")
        return plan.waypoints


class StackBlocks(_ColourTask):
    name = "stack_blocks"
    description = "stack one named block on another"
    pairs = tuple(itertools.permutations(("red", "green", "blue"), 2))
    phrasings = (
        "stack the {top} on the {bottom}",
        "put the {top} on top of the {bottom}",
        "place the {top} onto the {bottom}",
    )
    lift = 0.04  # carried this far above CARRY_Z, clear of the bottom item

    def object_specs(self):
        return self.item_specs()

    def variation_count(self):
        return len(self.pairs)

    def pair(self, variation: int) -> tuple[str, str]:
        top, bottom = self.pairs[variation % len(self.pairs)]
        return f"{top}_{self.kind}", f"{bottom}_{self.kind}"

    def init_episode(self, sim, rng, variation):
        for spec, xy in zip(
            self.item_specs(), sample_layout(rng, [BLOCK_R + 0.01] * len(self.colours)), strict=True
        ):
            sim.place_free(spec.name, (*xy, _half(self.kind)))
        return self.describe(variation)

    def words(self, variation):
        top, bottom = (n.replace("_", " ") for n in self.pair(variation))
        return {"top": top, "bottom": bottom}

    def success(self, sim, variation, task_vars):
        top, bottom = self.pair(variation)
        pt, pb = sim.body_pos(top), sim.body_pos(bottom)
        h = 2 * _half(self.kind)
        return bool(
            np.linalg.norm(pt[:2] - pb[:2]) < 0.025
            and abs(pt[2] - pb[2] - h) < 0.012
            and not sim.touching_fingers(top)
        )

    def expert(self, sim, variation):
        top, bottom = self.pair(variation)
        plan = _pick(WaypointPlan(True), sim, top, self.kind, lift_z=CARRY_Z + self.lift)
        pb = sim.body_pos(bottom)
        carry_z = CARRY_Z + self.lift
        return _place_on(plan, self.kind, pb[:2], pb[2] + _half(self.kind), carry_z=carry_z).waypoints


class StackCups(StackBlocks):
    name = "stack_cups"
    description = "stack one named cup on another (RLBench stacks all three; one pair here)"
    kind = "cup"
    colours = ("red", "blue", "green")
    pairs = (("red", "blue"), ("blue", "green"), ("green", "red"))
    lift = 0.08


class SlideBlockToColorTarget(_ColourTask):
    name = "slide_block_to_color_target"
    description = "push the block with the closed gripper onto the named coloured target"
    initial_gripper_open = False
    kind = "block"
    target_colours = ("green", "blue")
    item_colour = "red"
    phrasings = (
        "slide the {item} to the {colour} target",
        "push the {item} onto the {colour} square",
        "slide the {item} onto the {colour} target",
    )

    def object_specs(self):
        make = O.block if self.kind == "block" else O.cup
        return [make(self.item_colour), *(O.target(c) for c in self.target_colours)]

    def variation_count(self):
        return len(self.target_colours)

    def goal(self, variation: int) -> str:
        return f"{self.target_colours[variation % len(self.target_colours)]}_target"

    def init_episode(self, sim, rng, variation):
        item = f"{self.item_colour}_{self.kind}"
        for _ in range(200):
            start = sample_layout(rng, [0.04], region_x=(0.4, 0.56), region_y=(-0.16, 0.16))[0]
            direction = [np.array(d) for d in ((1, 0), (-1, 0), (0, 1), (0, -1))][rng.integers(4)]
            goal = start + direction * rng.uniform(0.1, 0.14)
            if 0.36 <= goal[0] <= 0.62 and abs(goal[1]) <= 0.24:
                break
        other = sample_layout(
            rng, [0.05], fixed=[(*start, 0.08), (*goal, 0.08), (*(start - direction * 0.06), 0.04)]
        )[0]
        sim.place_free(item, (*start, _half(self.kind)))
        chosen = self.goal(variation)
        for c in self.target_colours:
            name = f"{c}_target"
            sim.place_fixed(name, (*(goal if name == chosen else other), 0.0))
        return self.describe(variation)

    def words(self, variation):
        return {"item": f"{self.item_colour} {self.kind}", "colour": self.goal(variation).split("_")[0]}

    def success(self, sim, variation, task_vars):
        p = sim.body_pos(f"{self.item_colour}_{self.kind}")
        return inside_xy(p, sim.body_pos(self.goal(variation)), O.TARGET_HALF - 0.012) and p[2] < 0.06

    def expert(self, sim, variation):
        item = f"{self.item_colour}_{self.kind}"
        half = O.BLOCK_HALF if self.kind == "block" else O.CUP_RADIUS
        return (
            WaypointPlan(False)
            .push(sim.body_pos(item)[:2], half, sim.body_pos(self.goal(variation))[:2])
            .waypoints
        )


class SlideCupToColorTarget(SlideBlockToColorTarget):
    name = "slide_cup_to_color_target"
    split = "unseen"
    level = 1
    description = "push the cup onto the named coloured target (novel object for the seen push)"
    kind = "cup"
    item_colour = "blue"
    target_colours = ("green", "red")
