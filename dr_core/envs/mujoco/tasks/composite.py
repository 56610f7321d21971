"""Level-2 tasks of the AGNOSTOS set: seen skills composed anew on novel objects (pull a usb
stick out, take a lid off, take a plate off a rack, drop a ball through a hoop, carry a wand
over a wire, unplug a charger)."""

from __future__ import annotations

from typing import Any

import numpy as np

from dr_core.envs.mujoco import props as P
from dr_core.envs.mujoco.expert import CARRY_Z, WaypointPlan
from dr_core.envs.mujoco.tasks.base import Task, sample_layout
from dr_core.envs.mujoco.tasks.pick_place_framework import Item, draw_style, pick, put


def _touching(sim: Any, a: str, b: str) -> bool:
    """Whether any geom of body ``a`` (or its children) touches body ``b`` (or its children)."""
    ia, ib = sim.body_id(a), sim.body_id(b)
    for i in range(sim.data.ncon):
        c = sim.data.contact[i]
        b1 = sim._root_of(int(sim.model.geom_bodyid[c.geom1]), {ia, ib})
        b2 = sim._root_of(int(sim.model.geom_bodyid[c.geom2]), {ia, ib})
        if {b1, b2} == {ia, ib}:
            return True
    return False


class _Styled(Task):
    def __init__(self) -> None:
        self.style: dict[str, Any] = {}


class TakeUsbOutOfComputer(_Styled):
    name = "take_usb_out_of_computer"
    description = "pull the usb stick up out of the computer's port (the port faces up here)"
    TOP, PORT_H = 0.015, 0.012
    usb = Item("usb", "box", (0.012, 0.008, 0.036), "blue", 0.02)

    def object_specs(self):
        g = P.box_geom("computer_geom", (0.07, 0.1, self.TOP / 2), (0, 0, self.TOP / 2), "silver")
        z = self.TOP + self.PORT_H / 2
        for i, (half, pos) in enumerate(
            [
                ((0.004, 0.014, self.PORT_H / 2), (-0.03 + 0.018, 0, z)),
                ((0.004, 0.014, self.PORT_H / 2), (-0.03 - 0.018, 0, z)),
                ((0.014, 0.004, self.PORT_H / 2), (-0.03, 0.014, z)),
                ((0.014, 0.004, self.PORT_H / 2), (-0.03, -0.014, z)),
            ]
        ):
            g += P.box_geom(f"computer_port{i}", half, pos, "dark")
        return [P.fixed("computer", g), self.usb.spec()]

    def variation_count(self):
        return 1

    def init_episode(self, sim, rng, variation):
        c = np.array([rng.uniform(0.45, 0.58), rng.uniform(-0.16, 0.16)])
        sim.place_fixed("computer", (*c, 0.0))
        sim.place_free("usb", (c[0] - 0.03, c[1], self.TOP + self.usb.half + 0.001))
        self.style = draw_style(rng, False)
        return [
            "take usb out of computer",
            "unplug the usb stick from the computer",
            "pull the usb out of the computer",
        ]

    def success(self, sim, variation, task_vars):
        return bool(sim.body_pos("usb")[2] - self.usb.half > self.TOP + self.PORT_H + 0.04)

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        pick(plan, sim, self.usb, self.style, self.TOP + self.PORT_H, CARRY_Z)
        return plan.waypoints


class TakeLidOffSaucepan(_Styled):
    name = "take_lid_off_saucepan"
    description = "lift the lid off the saucepan by its knob and put it down on the table"
    RIM = 0.06
    lid = Item("saucepan_lid", "box", (0.065, 0.065, 0.005), "silver", 0.06)

    def object_specs(self):
        pan = P.open_box("saucepan", 0.06, 0.06, self.RIM, "grey")
        handle = P.box_geom("saucepan_handle", (0.012, 0.05, 0.006), (0, -0.1, self.RIM - 0.01), "dark")
        pan = P.fixed("saucepan", pan.xml[pan.xml.index(">") + 1 : pan.xml.rindex("</body>")] + handle)
        knob = P.box_geom(
            "saucepan_lid_knob",
            (0.01, 0.01, 0.03),
            (0, 0, 0.035),
            "dark",
            'friction="0.9 0.01 0.001" condim="4"',
        )
        lid = P.item("saucepan_lid", "box", self.lid.size, "silver", 0.06, extra_geoms=knob)
        return [pan, lid]

    def variation_count(self):
        return 1

    def init_episode(self, sim, rng, variation):
        pan, spot = sample_layout(rng, [0.16, 0.09], region_y=(-0.2, 0.2))
        sim.place_fixed("saucepan", (*pan, 0.0))
        sim.place_free("saucepan_lid", (*pan, self.RIM + 0.005 + 0.001))
        self.style = {**draw_style(rng, False), "spot": [float(spot[0]), float(spot[1])]}
        return ["take the lid off the saucepan", "lift the lid off the pan", "remove the saucepan's lid"]

    def success(self, sim, variation, task_vars):
        p, c = sim.body_pos("saucepan_lid"), sim.body_pos("saucepan")
        return bool(
            np.linalg.norm(p[:2] - c[:2]) > 0.1 and p[2] < 0.03 and not sim.touching_fingers("saucepan_lid")
        )

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        p = sim.body_pos("saucepan_lid")
        knob = Item("saucepan_lid", "box", (0.01, 0.01, 0.065), "dark")  # top of the knob = centre + 0.065
        pick(plan, sim, knob, self.style, p[2] + 0.005, CARRY_Z)
        held = plan.waypoints[-2].position[2] - (p[2] - 0.005)  # site above the lid's bottom
        put(plan, self.style["spot"], 0.0, held, {**self.style, "drop": False}, CARRY_Z)
        return plan.waypoints


class TakePlateOffColoredDishRack(_Styled):
    name = "take_plate_off_colored_dish_rack"
    description = "lift the plate out of the dish rack of the named colour and put it down on the table"
    colours = ("red", "green")
    BASE = 0.015
    plate = Item("plate", "box", (0.05, 0.005, 0.05), "white", 0.05)

    def object_specs(self):
        out = []
        for c in self.colours:
            n = f"{c}_rack"
            g = P.box_geom(f"{n}_base", (0.04, 0.05, self.BASE / 2), (0, 0, self.BASE / 2), c)
            for i, y in enumerate((0.011, -0.011)):
                g += P.box_geom(f"{n}_slot{i}", (0.03, 0.004, 0.0175), (0, y, self.BASE + 0.0175), c)
            out.append(P.fixed(n, g))
        return [*out, self.plate.spec()]

    def variation_count(self):
        return len(self.colours)

    def init_episode(self, sim, rng, variation):
        a, b, spot = sample_layout(rng, [0.085, 0.085, 0.08], region_y=(-0.22, 0.22))
        sim.place_fixed("red_rack", (*a, 0.0))
        sim.place_fixed("green_rack", (*b, 0.0))
        rack = a if variation % 2 == 0 else b
        sim.place_free("plate", (rack[0], rack[1], self.BASE + self.plate.half + 0.001))
        self.style = {**draw_style(rng, False), "spot": [float(spot[0]), float(spot[1])]}
        c = self.colours[variation % 2]
        return [
            f"take plate off the {c} colored dish rack",
            f"take the plate off the {c} rack",
            f"remove the plate from the {c} dish rack",
        ]

    def success(self, sim, variation, task_vars):
        p = sim.body_pos("plate")
        away = all(np.linalg.norm(p[:2] - sim.body_pos(f"{c}_rack")[:2]) > 0.08 for c in self.colours)
        return bool(away and p[2] < 0.07 and not sim.touching_fingers("plate"))

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        held = pick(plan, sim, self.plate, self.style, self.BASE + 0.035, 0.3)
        put(plan, self.style["spot"], 0.0, held, {**self.style, "drop": False, "gap": 0.02}, 0.3)
        return plan.waypoints


class BasketballInHoop(_Styled):
    name = "basketball_in_hoop"
    description = "pick up the ball and drop it through the hoop (scoring is latched)"
    RING_Z, RING_HALF = 0.2, 0.045
    ball = Item("basketball", "sphere", (0.021,), "orange", 0.04)

    def object_specs(self):
        z, h = self.RING_Z, self.RING_HALF
        g = P.cyl_geom("hoop_pole", 0.01, 0.14, (0.085, 0, 0.14), "grey") + P.box_geom(
            "hoop_board", (0.005, 0.07, 0.05), (0.075, 0, z + 0.04), "white"
        )
        for i, (half, pos) in enumerate(
            [
                ((h + 0.004, 0.004, 0.004), (0, h + 0.004, z)),
                ((h + 0.004, 0.004, 0.004), (0, -h - 0.004, z)),
                ((0.004, h, 0.004), (h + 0.004, 0, z)),
                ((0.004, h, 0.004), (-h - 0.004, 0, z)),
            ]
        ):
            g += P.box_geom(f"hoop_ring{i}", half, pos, "orange")
        return [P.fixed("hoop", g), self.ball.spec()]

    def variation_count(self):
        return 1

    def init_episode(self, sim, rng, variation):
        # The hoop stands at the back, the ball in front of it: the arm never reaches over the hoop.
        hoop = np.array([rng.uniform(0.55, 0.62), rng.uniform(-0.15, 0.15)])
        ball = sample_layout(rng, [0.05], region_x=(0.36, 0.46), fixed=[(*hoop, 0.1)])[0]
        sim.place_fixed("hoop", (*hoop, 0.0))
        sim.place_free("basketball", (*ball, self.ball.half))
        self.style = draw_style(rng, False)
        return [
            "put the ball in the hoop",
            "drop the basketball through the hoop",
            "score a basket with the ball",
        ]

    def on_tick(self, sim, task_vars):
        p, c = sim.body_pos("basketball"), sim.body_pos("hoop")
        inside = bool(np.all(np.abs(p[:2] - c[:2]) < self.RING_HALF + 0.01))
        if p[2] > self.RING_Z + 0.01 and inside:
            task_vars["above_hoop"] = True
        if task_vars.get("above_hoop") and p[2] < self.RING_Z - 0.03 and inside:
            task_vars["scored"] = True

    def success(self, sim, variation, task_vars):
        return bool(task_vars.get("scored"))

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        pick(plan, sim, self.ball, self.style, 0.0, 0.34)
        c = sim.body_pos("hoop")
        put(plan, c[:2], 0.0, 0.0, {"drop": True}, 0.34)
        return plan.waypoints


class BeatTheBuzz(_Styled):
    name = "beat_the_buzz"
    description = (
        "carry the wand along the wire to its far end without touching it (the wand passes above the wire)"
    )
    WIRE_Z, END = 0.12, 0.235  # the wand starts at -END, ends at +END (clear of the posts at 0.1)
    wand = Item("wand", "box", (0.015, 0.015, 0.03), "green", 0.03)

    def object_specs(self):
        z = self.WIRE_Z
        g = (
            P.box_geom("buzz_wire_post0", (0.006, 0.006, z / 2), (0, 0.1, z / 2), "grey")
            + P.box_geom("buzz_wire_post1", (0.006, 0.006, z / 2), (0, -0.1, z / 2), "grey")
            + P.box_geom("buzz_wire_geom", (0.003, 0.1, 0.003), (0, 0, z), "orange")
            + P.box_geom(
                "buzz_wire_end",
                (0.03, 0.03, 0.0008),
                (0, self.END, 0.0008),
                "red",
                'contype="0" conaffinity="0"',
            )
        )
        return [P.fixed("buzz_wire", g), self.wand.spec()]

    def variation_count(self):
        return 1

    def init_episode(self, sim, rng, variation):
        c = np.array([rng.uniform(0.42, 0.55), rng.uniform(-0.03, 0.03)])
        sim.place_fixed("buzz_wire", (*c, 0.0))
        sim.place_free("wand", (c[0] + rng.uniform(-0.01, 0.01), c[1] - self.END, self.wand.half))
        self.style = draw_style(rng, False)
        return [
            "beat the buzz",
            "move the wand along the wire without touching it",
            "guide the wand over the buzz wire",
        ]

    def on_tick(self, sim, task_vars):
        if _touching(sim, "wand", "buzz_wire"):
            task_vars["buzzed"] = True

    def success(self, sim, variation, task_vars):
        p, c = sim.body_pos("wand"), sim.body_pos("buzz_wire")
        at_end = np.linalg.norm(p[:2] - (c[:2] + np.array([0.0, self.END]))) < 0.03
        return bool(
            at_end and p[2] < 0.05 and not task_vars.get("buzzed") and not sim.touching_fingers("wand")
        )

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        cz = 0.23
        held = pick(plan, sim, self.wand, self.style, 0.0, cz)
        c = sim.body_pos("buzz_wire")
        plan.move((c[0], c[1] - 0.1, cz), "along")
        plan.move((c[0], c[1] + 0.1, cz), "along")
        put(plan, (c[0], c[1] + self.END), 0.0, held, {**self.style, "drop": False}, cz)
        return plan.waypoints


class UnplugCharger(_Styled):
    name = "unplug_charger"
    description = "grasp the charger against the wall socket and pull it away from the wall"
    charger = Item("charger", "box", (0.022, 0.018, 0.022), "white", 0.05)

    def object_specs(self):
        g = P.box_geom("wall_socket_geom", (0.01, 0.07, 0.07), (0, 0, 0.07), "cream") + P.box_geom(
            "wall_socket_plate",
            (0.002, 0.025, 0.025),
            (-0.011, 0, 0.03),
            "grey",
            'contype="0" conaffinity="0"',
        )
        return [P.fixed("wall_socket", g), self.charger.spec()]

    def variation_count(self):
        return 1

    def init_episode(self, sim, rng, variation):
        c = np.array([rng.uniform(0.56, 0.62), rng.uniform(-0.16, 0.16)])
        sim.place_fixed("wall_socket", (*c, 0.0))
        sim.place_free("charger", (c[0] - 0.01 - 0.013 - self.charger.size[0], c[1], self.charger.half))
        self.style = draw_style(rng, False)
        return ["unplug charger", "pull the charger out of the socket", "unplug the charger from the wall"]

    def success(self, sim, variation, task_vars):
        p, c = sim.body_pos("charger"), sim.body_pos("wall_socket")
        return bool(c[0] - p[0] > 0.11 and not sim.touching_fingers("charger"))

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        p = sim.body_pos("charger")
        gz = max(p[2] + self.charger.half - 0.005, 0.055)
        if self.style.get("reach", 2) == 2:
            plan.move((p[0], p[1], gz + 0.1), "approach")
        plan.move((p[0], p[1], gz), "descend")
        plan.gripper(False, "grasp")
        plan.move((p[0] - 0.1, p[1], gz + 0.01), "pull")
        return plan.gripper(True, "release").waypoints
