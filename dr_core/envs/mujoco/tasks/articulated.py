"""Tasks with articulated parts: a drawer (slide), buttons (slide, latching), a tap (hinge)
and a box lid (hinge)."""

from __future__ import annotations

import itertools

import numpy as np

from dr_core.envs.mujoco import objects as O
from dr_core.envs.mujoco.expert import (
    APPROACH_Z,
    CARRY_Z,
    FINGERTIP_BELOW_SITE,
    PUSHER_HALF,
    WaypointPlan,
    grasp_site_z,
)
from dr_core.envs.mujoco.tasks.base import Task, sample_layout
from dr_core.envs.mujoco.tasks.joint_framework import JointTask, grasp_and_turn

DRAWER_OPEN_SUCCESS = 0.1  # m pulled out
BUTTON_PRESSED = 0.006  # m pushed down
PULL = 0.13  # how far the expert pulls the drawer


def handle_xy(sim) -> np.ndarray:
    return sim.body_pos("drawer_handle")[:2]


def _open_drawer(plan: WaypointPlan, sim) -> WaypointPlan:
    h = handle_xy(sim)
    grasp_z = grasp_site_z(O.HANDLE_TOP) + 0.0
    grasp_z = max(grasp_z, O.DRAWER_PANEL_TOP + FINGERTIP_BELOW_SITE + 0.008)
    plan.move((h[0], h[1], grasp_z + 0.1), "approach")
    plan.move((h[0], h[1], grasp_z), "descend")
    plan.gripper(False, "grasp")
    plan.move((h[0] - PULL, h[1], grasp_z), "pull")
    return plan.gripper(True, "release")


class _Drawer(JointTask):
    """The drawer cabinet, at the back of the table."""

    fixture, joint = "cabinet", "drawer_joint"
    region = ((0.6, 0.66), (-0.12, 0.12))

    def object_specs(self):
        return O.cabinet()


class OpenDrawer(_Drawer):
    name = "open_drawer"
    description = "grasp the drawer handle and pull the drawer open"
    done_above = DRAWER_OPEN_SUCCESS
    phrasings = ("open the drawer", "pull the drawer open", "slide the drawer out")

    def expert(self, sim, variation):
        return _open_drawer(WaypointPlan(True), sim).waypoints


class CloseDrawer(_Drawer):
    name = "close_drawer"
    split = "unseen"
    level = 1
    rlbench_name = "close_drawer"
    description = "push the open drawer shut with the closed gripper (reverse of open_drawer)"
    initial_gripper_open = False
    start = (0.11, 0.14)
    done_below = 0.02
    phrasings = ("close the drawer", "push the drawer shut", "shut the drawer")

    def expert(self, sim, variation):
        c = sim.body_pos("cabinet")
        front = handle_xy(sim)[0] - 0.008  # the panel's front face
        closed_front = c[0] + O.DRAWER_FRONT_X - 0.008
        z = 0.12
        plan = WaypointPlan(False)
        plan.move((front - PUSHER_HALF - 0.03, c[1], APPROACH_Z + 0.04), "approach")
        plan.move((front - PUSHER_HALF - 0.03, c[1], z), "descend")
        return plan.move((closed_front - PUSHER_HALF + 0.004, c[1], z), "push").waypoints


class _Buttons(Task):
    colours = ("red", "green", "blue")
    initial_gripper_open = False

    def object_specs(self):
        return [O.button(c) for c in self.colours]

    def init_episode_buttons(self, sim, rng):
        for c, xy in zip(self.colours, sample_layout(rng, [0.06] * 3), strict=True):
            sim.place_fixed(f"{c}_button_base", (*xy, 0.0))
            sim.set_joint_value(f"{c}_button_joint", 0.0)

    def pressed(self, sim, name: str) -> bool:
        """Whether the button is held down now (presses are latched in ``press_order``)."""
        return sim.joint_value(f"{name}_joint") < -BUTTON_PRESSED

    def on_tick(self, sim, task_vars):
        order = task_vars.setdefault("press_order", [])
        for c in self.colours:
            name = f"{c}_button"
            if name not in order and self.pressed(sim, name):
                order.append(name)

    def _press(self, plan: WaypointPlan, sim, name: str) -> WaypointPlan:
        return plan.press(sim.body_pos(name)[:2], O.BUTTON_TOP, depth=0.015)


class PushButtons(_Buttons):
    name = "push_buttons"
    description = "press the button of the named colour"

    def variation_count(self):
        return len(self.colours)

    def target(self, variation: int) -> str:
        return f"{self.colours[variation % 3]}_button"

    def init_episode(self, sim, rng, variation):
        self.init_episode_buttons(sim, rng)
        c = self.target(variation).split("_")[0]
        return [f"push the {c} button", f"press the {c} button", f"push down the {c} button"]

    def success(self, sim, variation, task_vars):
        return self.target(variation) in task_vars.get("press_order", []) or self.pressed(
            sim, self.target(variation)
        )

    def expert(self, sim, variation):
        return self._press(WaypointPlan(False), sim, self.target(variation)).waypoints


class PushButtonsInOrder(_Buttons):
    name = "push_buttons_in_order"
    split = "unseen"
    level = 2
    description = "press two named buttons in the given order (composition of presses)"
    orders = tuple(itertools.permutations(("red", "green", "blue"), 2))

    def variation_count(self):
        return len(self.orders)

    def sequence(self, variation: int) -> tuple[str, str]:
        a, b = self.orders[variation % len(self.orders)]
        return f"{a}_button", f"{b}_button"

    def init_episode(self, sim, rng, variation):
        self.init_episode_buttons(sim, rng)
        a, b = (n.split("_")[0] for n in self.sequence(variation))
        return [
            f"press the {a} button, then the {b} button",
            f"push the {a} button and after it the {b} one",
            f"push the {a} and then the {b} button",
        ]

    def success(self, sim, variation, task_vars):
        return list(task_vars.get("press_order", []))[:2] == list(self.sequence(variation))

    def expert(self, sim, variation):
        plan = WaypointPlan(False)
        for name in self.sequence(variation):
            self._press(plan, sim, name)
        return plan.waypoints


class TurnTap(JointTask):
    name = "turn_tap"
    description = "grasp the tap handle and turn it a quarter turn in the named direction"
    fixture, joint = "tap_stem", "tap_joint"
    region = ((0.4, 0.58), (-0.18, 0.18))
    turn = 1.4  # rad the expert turns (success needs > 1.0)

    def object_specs(self):
        return [O.tap()]

    def variation_count(self):
        return 2

    def describe(self, variation):
        word = "clockwise" if variation % 2 == 0 else "anticlockwise"
        return [f"turn the tap {word}", f"rotate the tap handle {word}", f"twist the tap {word}"]

    def sign(self, variation: int) -> float:
        return -1.0 if variation % 2 == 0 else 1.0  # clockwise seen from above = negative yaw

    def success(self, sim, variation, task_vars):
        return self.sign(variation) * sim.joint_value(self.joint) > 1.0

    def expert(self, sim, variation):
        z = grasp_site_z(O.TAP_BAR_TOP)
        return grasp_and_turn(sim.body_pos("tap"), z, z + 0.1, self.sign(variation) * self.turn)


class CloseBox(JointTask):
    name = "close_box"
    split = "seen"
    rlbench_name = "close_box"
    description = "push the open lid of the box shut with the closed gripper"
    initial_gripper_open = False
    fixture, joint = "box", "lid_joint"
    region = ((0.4, 0.5), (-0.16, 0.16))
    start = O.LID_OPEN_ANGLE
    done_below = 0.2
    phrasings = ("close the box", "shut the lid of the box", "close the box lid")

    def object_specs(self):
        return O.box_with_lid()

    def expert(self, sim, variation):
        b = sim.body_pos("box")
        z = 0.2
        plan = WaypointPlan(False)
        plan.move((b[0] + 0.15, b[1], z + 0.06), "approach")
        plan.move((b[0] + 0.15, b[1], z), "descend")
        return plan.move((b[0] - 0.03, b[1], z), "push").waypoints


class PutItemInDrawer(_Drawer):
    name = "put_item_in_drawer"
    description = "open the drawer, then put the block in it"
    region = ((0.6, 0.66), (-0.06, 0.06))  # centred, so the block fits beside it

    def object_specs(self):
        return [*super().object_specs(), O.block("red")]

    def init_episode(self, sim, rng, variation):
        c = self.place(sim, rng)
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        xy = np.array([rng.uniform(0.4, 0.5), c[1] + side * rng.uniform(0.19, 0.22)])
        sim.place_free("red_block", (*xy, O.BLOCK_HALF))
        return [
            "open the drawer and put the red block in it",
            "put the red block in the drawer",
            "pull the drawer open and place the red block inside",
        ]

    def success(self, sim, variation, task_vars):
        d = sim.body_pos("drawer")
        p = sim.body_pos("red_block")
        inner = np.array([O.CABINET_HALF_X - 0.02, O.CABINET_HALF_Y - 0.03])
        inside = abs(p[0] - d[0]) < inner[0] and abs(p[1] - d[1]) < inner[1]
        return bool(inside and p[2] < 0.07 and not sim.touching_fingers("red_block"))

    def expert(self, sim, variation):
        plan = _open_drawer(WaypointPlan(True), sim)
        h = handle_xy(sim)
        plan.move((h[0] - PULL, h[1], CARRY_Z), "retreat")  # clear the handle before moving on
        b = sim.body_pos("red_block")
        plan.pick(b[:2], grasp_site_z(2 * O.BLOCK_HALF), lift_z=CARRY_Z)
        c = sim.body_pos("cabinet")
        # After the pull, the tray's exposed part is centred ~PULL/2 in front of the cabinet face.
        drop = np.array([c[0] - O.CABINET_HALF_X - 0.055, c[1]])
        plan.place(drop, O.DRAWER_FLOOR_TOP + 0.01 + grasp_site_z(2 * O.BLOCK_HALF), carry_z=CARRY_Z)
        return plan.waypoints
