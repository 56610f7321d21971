"""Articulated appliances of the AGNOSTOS set: doors and lids on one hinged-panel primitive
(fridge, microwave, laptop, toilet seat), a lamp with a push button, an oven knob.

Doors are pushed shut with the closed fingers along an arc around the hinge; lids standing
past vertical are pushed over from behind and fall shut; the lamp's button toggles the lamp
(latched in the task variables); the oven knob is grasped and turned like the tap.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from dr_core.envs.mujoco import props as P
from dr_core.envs.mujoco.expert import APPROACH_Z, FINGERTIP_BELOW_SITE, PUSHER_HALF, WaypointPlan
from dr_core.envs.mujoco.tasks.joint_framework import JointTask, grasp_and_turn
from dr_core.envs.mujoco.tasks.pick_place_framework import grasp_height

DOOR_T = 0.008  # half-thickness of a door or lid panel


def _rot(v: np.ndarray, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


class _CloseDoor(JointTask):
    """A cabinet with a door on a vertical hinge at its front (side ``side``: -1 = right, as
    seen from the robot; +1 = left), open at the start; the closed fingers push it shut."""

    initial_gripper_open = False
    fixture = "fridge"  # the carcass; its door is ``<fixture>_door``
    half: ClassVar[tuple[float, float, float]] = (0.08, 0.1, 0.3)  # hx, hy, height
    side: ClassVar[int] = -1
    colour: ClassVar[str] = "white"
    region = ((0.6, 0.64), (-0.04, 0.04))
    start = (1.2, 1.45)
    done_below = 0.2

    @property
    def joint(self) -> str:
        return f"{self.fixture}_door_joint"

    def object_specs(self):
        hx, hy, h = self.half
        t, c, n = 0.006, self.colour, self.fixture
        g = "".join(
            P.box_geom(f"{n}_{k}", half, pos, c)
            for k, half, pos in (
                ("back", (t, hy, h / 2), (hx - t, 0, h / 2)),
                ("left", (hx, t, h / 2), (0, hy - t, h / 2)),
                ("right", (hx, t, h / 2), (0, -hy + t, h / 2)),
                ("top", (hx, hy, t), (0, 0, h - t)),
                ("bottom", (hx, hy, t), (0, 0, t)),
            )
        )
        s = self.side
        return P.hinged(
            n,
            "door",
            g,
            hinge_pos=(-hx - DOOR_T, s * hy, 0.0),
            axis=(0, 0, -s),
            panel_half=(DOOR_T, hy, h / 2 - 0.004),
            panel_offset=(0, -s * hy, h / 2),
            open_max=1.65,
            colour="silver",
            damping=0.3,
            frictionloss=0.02,
        )

    def _pusher_at(self, sim, q: float, standoff: float, r: float) -> np.ndarray:
        hx, hy, _ = self.half
        c = sim.body_pos(self.fixture)[:2]
        hinge = c + np.array([-hx - DOOR_T, self.side * hy])
        a = -self.side * q
        u = _rot(np.array([0.0, -self.side]), a)
        n = _rot(np.array([-1.0, 0.0]), a)
        return hinge + r * u + n * (DOOR_T + PUSHER_HALF + standoff)

    def expert(self, sim, variation):
        q0 = sim.joint_value(self.joint)
        r = 1.4 * self.half[1]  # 70 % of the door's width from the hinge
        plan = WaypointPlan(False)
        # The upper finger links push the door's top edge; the hand stays above the door.
        z = self.half[2] + 0.012
        p = self._pusher_at(sim, q0 + 0.25, 0.03, r)
        plan.move((p[0], p[1], z + 0.08), "approach")
        plan.move((p[0], p[1], z), "descend")
        for q in (q0 * 0.55, 0.03):
            p = self._pusher_at(sim, q, -0.002, r)
            plan.move((p[0], p[1], z), "push")
        return plan.waypoints


class CloseFridge(_CloseDoor):
    name = "close_fridge"
    description = "push the open fridge door shut (a hinged door on a box carcass)"
    phrasings = ("close the fridge", "shut the fridge door", "push the fridge door closed")


class CloseMicrowave(_CloseDoor):
    name = "close_microwave"
    description = "push the open microwave door shut (the same hinged door, smaller, hinged left)"
    fixture = "microwave"
    half = (0.07, 0.09, 0.14)
    side = 1
    colour = "dark"
    phrasings = ("close the microwave", "shut the microwave door", "push the microwave door closed")


class _CloseLid(JointTask):
    """A base with a panel hinged along y at its back top edge, standing just past vertical;
    pushed over from behind it falls shut."""

    initial_gripper_open = False
    fixture = "laptop"  # the base; its panel is ``<fixture>_<part>``
    part: ClassVar[str] = "lid"
    half: ClassVar[tuple[float, float, float]] = (0.08, 0.1, 0.015)  # hx, hy, hinge height
    start = (1.72, 1.82)
    colour: ClassVar[str] = "grey"
    bowl: ClassVar[bool] = False  # the base is an open box (a toilet bowl), else a slab
    region = ((0.42, 0.5), (-0.14, 0.14))
    done_below = 0.2

    @property
    def joint(self) -> str:
        return f"{self.fixture}_{self.part}_joint"

    def object_specs(self):
        hx, hy, h = self.half
        if self.bowl:
            g = P.open_box(self.fixture, hx, hy, h, self.colour).xml
            g = g[g.index(">") + 1 : g.rindex("</body>")]  # the box's geoms, inside our body
        else:
            g = P.box_geom(f"{self.fixture}_geom", (hx, hy, h / 2), (0, 0, h / 2), self.colour)
        return P.hinged(
            self.fixture,
            self.part,
            g,
            hinge_pos=(hx, 0, h),
            axis=(0, 1, 0),
            panel_half=(hx, hy, 0.004),
            panel_offset=(-hx, 0, 0.004),
            open_max=1.9,
            colour="dark" if not self.bowl else "white",
            damping=0.005,
        )

    def expert(self, sim, variation):
        b = sim.body_pos(self.fixture)
        hx, _, h = self.half
        hinge_x = b[0] + hx
        tip = h + 2 * hx  # the open panel's top
        z = tip - 0.02 + FINGERTIP_BELOW_SITE - 0.02  # fingertips on the panel's upper part
        plan = WaypointPlan(False)
        plan.move((hinge_x + 0.09, b[1], z + 0.06), "approach")
        plan.move((hinge_x + 0.09, b[1], z), "descend")
        plan.move((hinge_x - 0.03, b[1], z), "push")
        # Up and away while the panel falls shut (the push leaves it just past vertical).
        return plan.move((hinge_x - 0.03, b[1], z + 0.08), "retreat").waypoints


class CloseLaptopLid(_CloseLid):
    name = "close_laptop_lid"
    description = "push the open laptop lid over so it falls shut (the hinged-panel primitive as a lid)"
    phrasings = ("close laptop lid", "close the laptop", "shut the lid of the laptop")


class ToiletSeatDown(_CloseLid):
    name = "toilet_seat_down"
    description = "push the raised toilet seat over so it falls down onto the bowl"
    fixture = "toilet"
    part = "seat"
    half = (0.07, 0.075, 0.07)
    start = (1.7, 1.8)
    colour = "white"
    bowl = True
    phrasings = ("toilet seat down", "put the toilet seat down", "lower the toilet seat")


# -- the lamp -----------------------------------------------------------------------------------
class _Lamp(JointTask):
    """A lamp whose foot carries a push button; each press toggles the light."""

    initial_gripper_open = False
    fixture, joint = "lamp", "lamp_button_joint"
    region = ((0.4, 0.58), (-0.18, 0.18))
    start_on: ClassVar[bool] = False

    def object_specs(self):
        g = (
            P.box_geom("lamp_foot", (0.07, 0.06, 0.01), (0.01, 0, 0.01), "grey")
            + P.cyl_geom("lamp_pole", 0.008, 0.1, (0.06, 0, 0.1), "silver")
            + P.cyl_geom("lamp_shade", 0.04, 0.03, (0.06, 0, 0.21), "cream", 'contype="0" conaffinity="0"')
            + P.box_geom(
                "lamp_bulb", (0.015, 0.015, 0.015), (0.06, 0, 0.17), "grey", 'contype="0" conaffinity="0"'
            )
        )
        return P.push_button("lamp_button", "lamp", g, (-0.03, 0.0, 0.035), "red")

    def _show(self, sim, on: bool) -> None:
        gid = sim.model.geom("lamp_bulb").id
        sim.model.geom_rgba[gid] = (1.0, 0.95, 0.3, 1.0) if on else (0.4, 0.4, 0.42, 1.0)

    def on_reset(self, sim, task_vars):
        task_vars["lamp_on"] = self.start_on
        task_vars["button_down"] = False
        self._show(sim, self.start_on)

    def on_tick(self, sim, task_vars):
        down = sim.joint_value(self.joint) < -0.006
        if down and not task_vars.get("button_down"):
            task_vars["lamp_on"] = not task_vars.get("lamp_on", self.start_on)
            self._show(sim, task_vars["lamp_on"])
        task_vars["button_down"] = down

    def success(self, sim, variation, task_vars):  # the light's latched state, not the button's
        return bool(task_vars.get("lamp_on", self.start_on)) != self.start_on

    def expert(self, sim, variation):
        b = sim.body_pos("lamp_button")
        return WaypointPlan(False).press(b[:2], 0.04, depth=0.015).waypoints


class LampOn(_Lamp):
    name = "lamp_on"
    description = "press the lamp's button to switch it on (the light is off at the start)"
    phrasings = ("turn on the light", "switch the lamp on", "press the button to turn the lamp on")


class LampOff(_Lamp):
    name = "lamp_off"
    description = "press the lamp's button to switch it off (the light is on at the start)"
    start_on = True
    phrasings = ("turn off the light", "switch the lamp off", "press the button to turn the lamp off")


# -- the oven -----------------------------------------------------------------------------------
class TurnOvenOn(JointTask):
    name = "turn_oven_on"
    description = "grasp the oven's knob and turn it (the tap's turn on a novel object)"
    fixture, joint = "oven", "oven_knob_joint"
    region = ((0.5, 0.58), (-0.15, 0.15))
    done_above = 1.0
    phrasings = ("turn on the oven", "switch the oven on", "turn the oven knob to on")
    OVEN_TOP, STEM_TOP = 0.12, 0.16
    BAR = (0.03, 0.008, 0.012)

    def object_specs(self):
        g = P.box_geom(
            "oven_geom", (0.09, 0.12, self.OVEN_TOP / 2), (0, 0, self.OVEN_TOP / 2), "dark"
        ) + P.cyl_geom(
            "oven_stem",
            0.006,
            (self.STEM_TOP - self.OVEN_TOP) / 2,
            (-0.05, 0, (self.STEM_TOP + self.OVEN_TOP) / 2),
            "silver",
        )
        return P.knob("oven_knob", "oven", g, self.STEM_TOP, self.BAR, "silver", xy=(-0.05, 0.0))

    def expert(self, sim, variation):
        z = grasp_height(self.STEM_TOP + 2 * self.BAR[2], self.OVEN_TOP)
        return grasp_and_turn(sim.body_pos("oven_knob"), z, max(z + 0.1, APPROACH_Z), 1.4)


__all__ = [
    "CloseFridge",
    "CloseLaptopLid",
    "CloseMicrowave",
    "LampOff",
    "LampOn",
    "ToiletSeatDown",
    "TurnOvenOn",
]
