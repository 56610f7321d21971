"""Level-3 (compositional) unseen tasks: two or three seen tasks' patterns in one episode, under
one instruction (open the drawer, take the block out and put it on the plate; stack the cups,
then press the button).

Each task is chosen so that no seen task's demos hold the expert plan's whole skill-token set
(verbs and verb bigrams, :func:`dr_core.retrieve.coverage_tokens`), while the seen demos
together do: the verbs come from different seen tasks, and each stage is joined to the next
the way the seen multi-stage demos join theirs (the gripper lets go, rises straight up, then
reaches for the next object), so the junction bigrams are seen ones too. That is why a stage
that ends with closed fingers on a pushed object (a slide, a press, a closing push) comes last:
no seen demo continues after one. A pushing stage that follows a release pushes with the open
fingers (a press with one fingertip), since closing them would be a grasp no seen demo has there.

The experts reuse the seen tasks' own motions (:func:`follow` replays a seen expert's
waypoints on the composed plan) and the pick-and-place framework's ``pick`` / ``put``; the
success predicates check the final composed state (the block in the box and the lid shut).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from dr_core.envs.exceptions import ExpertError
from dr_core.envs.mujoco import objects as O
from dr_core.envs.mujoco import props as P
from dr_core.envs.mujoco.expert import (
    APPROACH_Z,
    CARRY_Z,
    PUSHER_HALF,
    Waypoint,
    WaypointPlan,
    grasp_site_z,
)
from dr_core.envs.mujoco.tasks.articulated import (
    BUTTON_PRESSED,
    PULL,
    CloseBox,
    OpenDrawer,
    PutItemInDrawer,
    TurnTap,
)
from dr_core.envs.mujoco.tasks.base import Task, inside_xy, sample_layout
from dr_core.envs.mujoco.tasks.household import CloseJar, PutMoneyInSafe
from dr_core.envs.mujoco.tasks.joint_framework import grasp_and_turn
from dr_core.envs.mujoco.tasks.pick_place import PutBlockInBin, StackCups
from dr_core.envs.mujoco.tasks.pick_place_framework import Item, Site, draw_style, pick, put

DRAWER_SHUT = 0.02  # m out: the drawer counts as closed (as close_drawer judges it)
FINGERTIP_PAD = 0.0075  # an open fingertip's centre lies this far beyond the finger's travel


# -- composing plans ----------------------------------------------------------------------------
def _yaw(wp: Waypoint) -> float:
    """The yaw of a top-down waypoint (the inverse of :func:`expert.top_down`)."""
    return 2.0 * math.atan2(wp.quat_wxyz[2], wp.quat_wxyz[1])


def follow(plan: WaypointPlan, waypoints: Sequence[Waypoint], start_open: bool) -> WaypointPlan:
    """Append a seen expert's waypoints (written for a start with the gripper ``start_open``)
    to ``plan``: its moves as they are, its gripper changes as changes. A pushing expert written
    for closed fingers pushes with whatever the plan holds them as."""
    was = start_open
    for wp in waypoints:
        if wp.gripper_open != was:
            if wp.gripper_open == plan.gripper_open:
                raise ExpertError(
                    f"the followed expert changes the gripper to the state it is in ({wp.note})"
                )
            plan.gripper(wp.gripper_open, wp.note)
            was = wp.gripper_open
        else:
            plan.move(wp.position, wp.note, yaw=_yaw(wp))
    return plan


def retreat(plan: WaypointPlan, z: float = CARRY_Z) -> WaypointPlan:
    """Straight up from where the last stage let go, clear of what it placed."""
    assert plan.position is not None
    return plan.move((plan.position[0], plan.position[1], z), "retreat")


def press_open(plan: WaypointPlan, button_xy: Sequence[float], away: Sequence[float]) -> WaypointPlan:
    """Press a button with one open fingertip: the site sits a fingertip's offset beside it, the
    other finger on the side away from ``away`` (a tower the hand must not touch)."""
    from dr_core.envs.mujoco.scene import FINGER_OPEN  # here: the registry must not import mujoco

    side = 1.0 if away[1] > button_xy[1] else -1.0
    offset = FINGER_OPEN + FINGERTIP_PAD  # the other fingertip lies two offsets off, away
    xy = (button_xy[0], button_xy[1] - side * offset)
    return plan.press(xy, O.BUTTON_TOP, depth=0.015)


def shut_drawer(plan: WaypointPlan, sim: Any, out_by: float) -> WaypointPlan:
    """close_drawer's push (in front of the panel, down, push to the closed front) for a drawer
    that stands ``out_by`` m open when the push begins."""
    c = sim.body_pos("cabinet")
    closed_front = c[0] + O.DRAWER_FRONT_X - 0.008  # the panel's front face, drawer shut
    start = closed_front - out_by - PUSHER_HALF - 0.03
    z = 0.12  # the panel's face, below the handle's top
    plan.move((start, c[1], APPROACH_Z + 0.04), "approach")
    plan.move((start, c[1], z), "descend")
    return plan.move((closed_front - PUSHER_HALF + 0.004, c[1], z), "push")


def _no_drop(rng: np.random.Generator) -> dict[str, Any]:
    """An expert style whose releases are all lowered: a drop from the carry height leaves no
    height to retreat from before the next stage."""
    return {**draw_style(rng, False), "drop": False}


class _Level3:
    """The split and level of the compositional tasks (the suite's own, not AGNOSTOS names),
    and the expert's per-episode style, which the env restores with a saved state."""

    split: ClassVar[str] = "unseen"
    level: ClassVar[int] = 3
    rlbench_name: ClassVar[str | None] = None

    def __init__(self) -> None:
        super().__init__()
        self.style: dict[str, Any] = {}


# -- the box: put in, then shut -----------------------------------------------------------------
class PutBlockInBoxAndClose(_Level3, CloseBox):
    """put_block_in_bin's insert into the open box, then close_box's push on its lid."""

    name = "put_block_in_box_and_close"
    description = "put the named block into the open box, then push its lid shut"
    initial_gripper_open = True
    colours = ("red", "green")
    release_above_walls = 0.02  # the open fingers span wider than the box: let go above its walls

    def object_specs(self):
        return [*super().object_specs(), *(O.block(c) for c in self.colours)]

    def variation_count(self):
        return len(self.colours)

    def block(self, variation: int) -> str:
        return f"{self.colours[variation % len(self.colours)]}_block"  # O.block's name

    def init_episode(self, sim, rng, variation):
        b = self.place(sim, rng)
        # In front of the box or beside it, never behind: the way there from the start pose then
        # stays clear of the open lid, which stands up over the box's back edge.
        xy = sample_layout(rng, [0.045] * len(self.colours), (0.36, b[0]), fixed=[(b[0], b[1], 0.11)])
        for c, p in zip(self.colours, xy, strict=True):
            sim.place_free(f"{c}_block", (*p, O.BLOCK_HALF))
        self.style = _no_drop(rng)
        w = self.block(variation).replace("_", " ")
        return [
            f"put the {w} in the box and close the lid",
            f"place the {w} inside the box, then shut the box",
            f"drop the {w} into the box and close it",
        ]

    def block_in_box(self, sim, name: str) -> bool:
        p = sim.body_pos(name)
        return bool(
            inside_xy(p, sim.body_pos("box"), O.BOX_HALF - 0.012)
            and p[2] < O.BOX_HEIGHT
            and not sim.touching_fingers(name)
        )

    def success(self, sim, variation, task_vars):
        return super().success(sim, variation, task_vars) and self.block_in_box(sim, self.block(variation))

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        colour = self.colours[variation % len(self.colours)]
        held = pick(plan, sim, Item(f"{colour}_block", "box", (O.BLOCK_HALF,) * 3, colour), self.style)
        b = sim.body_pos("box")
        put(plan, b[:2], O.BOX_HEIGHT, held, self.style, CARRY_Z, release_above=self.release_above_walls)
        retreat(plan, CARRY_Z + 0.04)  # the fingertips pass over the open lid's top edge
        return follow(plan, super().expert(sim, variation), start_open=False).waypoints


# -- the drawer ---------------------------------------------------------------------------------
class PutBlockInDrawerAndClose(_Level3, PutItemInDrawer):
    """open_drawer + put_item_in_drawer's insert, then close_drawer's push (seen in close_box)."""

    name = "put_block_in_drawer_and_close"
    description = "open the drawer, put the block in it, then push the drawer shut"

    def init_episode(self, sim, rng, variation):
        super().init_episode(sim, rng, variation)
        return [
            "open the drawer, put the red block in it and close it",
            "put the red block away in the drawer and shut the drawer",
            "pull the drawer open, place the red block inside, then push the drawer closed",
        ]

    def success(self, sim, variation, task_vars):
        return sim.joint_value(self.joint) < DRAWER_SHUT and super().success(sim, variation, task_vars)

    def expert(self, sim, variation):
        plan = follow(WaypointPlan(True), super().expert(sim, variation), start_open=True)
        retreat(plan)
        return shut_drawer(plan, sim, PULL).waypoints


def _plate_site() -> Site:
    """The plate (put_block_on_plate's) as a destination."""
    return Site(
        name="plate",
        make=lambda: [O.plate()],
        radius=O.PLATE_RADIUS + 0.01,
        surface=O.PLATE_HEIGHT,
        inner=(O.PLATE_RADIUS - 0.02, O.PLATE_RADIUS - 0.02),
        top=O.PLATE_HEIGHT,
    )


PANEL_BACK = O.DRAWER_FRONT_X + 0.008  # the drawer panel's inner face, x from the drawer


def on_site(sim: Any, item: Item, site: Site) -> bool:
    """``item`` rests on ``site``'s support surface, within its inner extents, let go of."""
    p = sim.body_pos(item.name)
    return bool(
        inside_xy(p, sim.body_pos(site.name), site.inner[0])
        and abs(p[2] - (site.surface + item.half)) < 0.015
        and not sim.touching_fingers(item.name)
    )


class _FromDrawer(_Level3, OpenDrawer):
    """The drawer cabinet with ``item`` on its tray and ``dest`` beside the cabinet."""

    region = ((0.6, 0.66), (-0.06, 0.06))  # centred, so the destination fits beside it
    # Ajar: the item, just behind the panel, shows through the gap (the cameras see every
    # object at reset), and open_drawer's pull from there stays within the drawer's travel.
    start = (0.02, 0.025)
    item: ClassVar[Item]
    dest: ClassVar[Site]

    def object_specs(self):
        return [*super().object_specs(), self.item.spec(), *self.dest.make()]

    def lay_out(self, sim, rng) -> None:
        """The cabinet (and the drawer's start), the item on the tray, the destination to one side."""
        c = self.place(sim, rng)
        out = sim.joint_value(self.joint)
        x = c[0] - out + PANEL_BACK + 0.004 + self.item.size[0]  # its front just behind the panel
        sim.place_free(self.item.name, (x, c[1], O.DRAWER_FLOOR_TOP + self.item.half))
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        dest = np.array([rng.uniform(0.4, 0.47), c[1] + side * rng.uniform(0.2, 0.22)])
        sim.place_fixed(self.dest.name, (*dest, 0.0))
        self.style = {**_no_drop(rng), "reach": 2}  # above the tray, then down: the panel is in the way

    def success(self, sim, variation, task_vars):
        """The drawer as the task leaves it (its ``done_*`` threshold) and the item delivered."""
        return super().success(sim, variation, task_vars) and on_site(sim, self.item, self.dest)

    def deliver(self, plan: WaypointPlan, sim, shift_x: float) -> WaypointPlan:
        """Pick the item off the tray (``shift_x`` from where it starts: the drawer moves it) and
        put it on the destination."""
        held = pick(plan, sim, self.item, self.style, O.DRAWER_FLOOR_TOP, offset_xy=(shift_x, 0.0))
        return put(plan, sim.body_pos(self.dest.name)[:2], self.dest.surface, held, self.style, CARRY_Z)


class TakeBlockOutOfDrawer(_FromDrawer):
    """open_drawer, then pick_and_lift's pick out of the tray, then a place (place_cups)."""

    name = "take_block_out_of_drawer"
    description = "open the drawer, take the block out of it and put the block on the plate"
    item = Item("red_block", "box", (O.BLOCK_HALF,) * 3, "red")
    dest = _plate_site()

    def init_episode(self, sim, rng, variation):
        self.lay_out(sim, rng)
        return [
            "open the drawer, take the red block out and put it on the plate",
            "pull the drawer open and move the red block from it onto the plate",
            "get the red block out of the drawer and place it on the plate",
        ]

    def expert(self, sim, variation):
        plan = follow(WaypointPlan(True), super().expert(sim, variation), start_open=True)
        retreat(plan)
        return self.deliver(plan, sim, -PULL).waypoints


class TakeLidFromDrawerAndCloseJar(TakeBlockOutOfDrawer):
    """open_drawer, then pick_and_lift's pick out of the tray, then close_jar's lid on the jar."""

    name = "take_lid_from_drawer_and_close_jar"
    description = "open the drawer, take the jar's lid out of it and put the lid on the jar"
    item = CloseJar.items[0]
    dest = CloseJar.sites[0]

    def init_episode(self, sim, rng, variation):
        self.lay_out(sim, rng)
        return [
            "open the drawer, take out the lid and close the red jar",
            "get the lid from the drawer and put it on the red jar",
            "pull the drawer open, take the jar lid and screw it on the red jar",
        ]


class TakeBlockFromDrawerAndClose(_FromDrawer):
    """A pick out of the open drawer, a place (place_cups), then close_drawer's push."""

    name = "take_block_from_drawer_and_close"
    description = "take the block out of the open drawer, put it on the plate, then push the drawer shut"
    start = (0.11, 0.14)  # as close_drawer starts
    done_above = None
    done_below = DRAWER_SHUT
    item = TakeBlockOutOfDrawer.item
    dest = _plate_site()

    def init_episode(self, sim, rng, variation):
        self.lay_out(sim, rng)
        return [
            "take the red block out of the drawer, put it on the plate and close the drawer",
            "move the red block from the open drawer onto the plate, then shut the drawer",
            "put the red block from the drawer on the plate and push the drawer closed",
        ]

    def expert(self, sim, variation):
        plan = self.deliver(WaypointPlan(True), sim, 0.0)
        retreat(plan)
        return shut_drawer(plan, sim, sim.joint_value(self.joint)).waypoints


# -- then press the button ----------------------------------------------------------------------
class _ThenPress:
    """A last stage that presses ``button`` (a push_buttons button) with one open fingertip; the
    press counts while :meth:`ready` holds (the first stage is done), the order the instruction
    asks for."""

    button: ClassVar[str] = "green_button"

    def ready(self, sim) -> bool:
        raise NotImplementedError

    def place_button(self, sim, xy) -> None:
        sim.place_fixed(f"{self.button}_base", (*xy, 0.0))
        sim.set_joint_value(f"{self.button}_joint", 0.0)

    def on_reset(self, sim, task_vars):
        task_vars["pressed_after"] = False

    def on_tick(self, sim, task_vars):
        if not task_vars.get("pressed_after"):
            down = sim.joint_value(f"{self.button}_joint") < -BUTTON_PRESSED
            task_vars["pressed_after"] = bool(down and self.ready(sim))

    def pressed_after(self, task_vars) -> bool:
        return bool(task_vars.get("pressed_after"))


class StackCupsThenPressButton(_Level3, _ThenPress, StackCups):
    """stack_cups, then push_buttons' press."""

    name = "stack_cups_then_press_button"
    description = "stack one named cup on the other, then press the button"
    colours = ("red", "blue")
    pairs = (("red", "blue"), ("blue", "red"))
    phrasings = (
        "stack the {top} on the {bottom}, then press the button",
        "put the {top} on top of the {bottom} and push the button",
        "place the {top} onto the {bottom}, then push down the button",
    )

    def object_specs(self):
        return [*super().object_specs(), O.button("green")]

    def init_episode(self, sim, rng, variation):
        *cups, button = sample_layout(rng, [0.045] * len(self.colours) + [0.06])
        for spec, p in zip(self.item_specs(), cups, strict=True):
            sim.place_free(spec.name, (*p, O.CUP_HEIGHT / 2))
        self.place_button(sim, button)
        return self.describe(variation)

    def ready(self, sim) -> bool:
        return any(StackCups.success(self, sim, v, {}) for v in range(len(self.pairs)))

    def success(self, sim, variation, task_vars):
        return self.pressed_after(task_vars) and super().success(sim, variation, task_vars)

    def expert(self, sim, variation):
        plan = follow(WaypointPlan(True), super().expert(sim, variation), start_open=True)
        retreat(plan, CARRY_Z + self.lift)
        _, bottom = self.pair(variation)
        return press_open(plan, sim.body_pos(self.button)[:2], sim.body_pos(bottom)[:2]).waypoints


class PutBlockInBinThenPressButton(_Level3, _ThenPress, PutBlockInBin):
    """put_block_in_bin, then push_buttons' press."""

    name = "put_block_in_bin_then_press_button"
    description = "put the named block into the bin, then press the button"
    phrasings = (
        "put the {item} in the bin, then press the button",
        "drop the {item} into the bin and push the button",
        "place the {item} in the bin, then push down the button",
    )

    def object_specs(self):
        return [*super().object_specs(), O.button("green")]

    def init_episode(self, sim, rng, variation):
        bin_, *blocks, button = sample_layout(rng, [O.BIN_HALF * 1.42] + [0.035] * len(self.colours) + [0.06])
        sim.place_fixed("bin", (*bin_, 0.0))
        for spec, p in zip(self.item_specs(), blocks, strict=True):
            sim.place_free(spec.name, (*p, O.BLOCK_HALF))
        self.place_button(sim, button)
        return self.describe(variation)

    def ready(self, sim) -> bool:
        return any(PutBlockInBin.success(self, sim, v, {}) for v in range(len(self.colours)))

    def success(self, sim, variation, task_vars):
        return self.pressed_after(task_vars) and super().success(sim, variation, task_vars)

    def expert(self, sim, variation):
        plan = follow(WaypointPlan(True), super().expert(sim, variation), start_open=True)
        retreat(plan)
        return press_open(plan, sim.body_pos(self.button)[:2], sim.body_pos("bin")[:2]).waypoints


# -- then turn ----------------------------------------------------------------------------------
SAFE_HX, SAFE_HY, SAFE_WALL = 0.07, 0.08, 0.09
KNOB_TOP, KNOB_BAR = 0.1, (0.03, 0.008, 0.012)  # the knob's stem top and bar half extents
KNOB_X = -SAFE_HX - 0.035  # on a post in front of the safe, the fingers clear of its front wall


def _safe_with_knob() -> list[O.ObjectSpec]:
    """put_money_in_safe's safe with a turnable knob on a post in front of it."""
    box = P.open_box("safe", SAFE_HX, SAFE_HY, SAFE_WALL, "dark")
    walls = box.xml[box.xml.index(">") + 1 : box.xml.rindex("</body>")]
    post = P.cyl_geom("safe_post", 0.007, KNOB_TOP / 2, (KNOB_X, 0, KNOB_TOP / 2), "grey")
    return P.knob("safe_knob", "safe", walls + post, KNOB_TOP, KNOB_BAR, "silver", xy=(KNOB_X, 0.0))


class PutMoneyInSafeAndTurnKnob(_Level3, PutMoneyInSafe):
    """put_money_in_safe, then turn_tap's grasp and turn (on the safe's knob)."""

    name = "put_money_in_safe_and_turn_knob"
    description = "put the money into the safe, then turn the safe's knob clockwise to lock it"
    sites = (
        Site(
            name="safe",
            make=_safe_with_knob,
            radius=0.14,
            surface=0.01,
            inner=(SAFE_HX - 0.01, SAFE_HY - 0.01),
            top=SAFE_WALL,
            container=True,
        ),
    )
    turn = -1.4  # clockwise seen from above, as turn_tap turns
    region_x = (0.48, 0.62)  # the knob stands in front of the safe, toward the robot: kept reachable

    def init_episode(self, sim, rng, variation):
        self.place_objects(sim, rng)
        sim.set_joint_value("safe_knob_joint", 0.0)
        self.style = _no_drop(rng)
        return [
            "put the money in the safe and turn the knob clockwise to lock it",
            "place the money inside the safe, then turn the safe's knob clockwise",
            "store the money in the safe and lock it by turning the knob clockwise",
        ]

    def success(self, sim, variation, task_vars):
        turned = sim.joint_value("safe_knob_joint") * np.sign(self.turn) > 1.0
        return bool(turned and super().success(sim, variation, task_vars))

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        follow(plan, super().expert(sim, variation), start_open=True)
        retreat(plan, self.carry_z())
        z = grasp_site_z(KNOB_TOP + 2 * KNOB_BAR[2])
        turn = grasp_and_turn(sim.body_pos("safe_knob"), z, max(z + 0.1, APPROACH_Z), self.turn)
        return follow(plan, turn, start_open=True).waypoints


SINK_HALF, SINK_WALL = 0.07, 0.04
CUP = Item("red_cup", "cylinder", (O.CUP_RADIUS, O.CUP_HEIGHT / 2), "red", 0.06)


class PutCupInSinkAndTurnTap(_Level3, TurnTap):
    """A place into the sink (place_cups), then turn_tap."""

    name = "put_cup_in_sink_and_turn_tap"
    description = "put the cup in the sink, then turn the tap in the named direction"

    def object_specs(self):
        sink = P.open_box("sink", SINK_HALF, SINK_HALF, SINK_WALL, "grey")
        return [*super().object_specs(), sink, CUP.spec()]

    def init_episode(self, sim, rng, variation):
        tap, sink, cup = sample_layout(rng, [0.07, SINK_HALF * 1.42, CUP.radius])
        sim.place_fixed(self.fixture, (*tap, 0.0))
        sim.set_joint_value(self.joint, 0.0)
        sim.place_fixed("sink", (*sink, 0.0))
        sim.place_free(CUP.name, (*cup, CUP.half))
        self.style = _no_drop(rng)
        word = "clockwise" if variation % 2 == 0 else "anticlockwise"
        return [
            f"put the red cup in the sink and turn the tap {word}",
            f"place the red cup in the sink, then rotate the tap handle {word}",
            f"move the red cup into the sink and twist the tap {word}",
        ]

    def cup_in_sink(self, sim) -> bool:
        p = sim.body_pos(CUP.name)
        return bool(
            inside_xy(p, sim.body_pos("sink"), SINK_HALF - 0.02)
            and p[2] < SINK_WALL + CUP.half
            and not sim.touching_fingers(CUP.name)
        )

    def success(self, sim, variation, task_vars):
        return super().success(sim, variation, task_vars) and self.cup_in_sink(sim)

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        cz = CARRY_Z + 0.03  # the cup clears the tap's handle
        held = pick(plan, sim, CUP, self.style, carry_z=cz)
        put(plan, sim.body_pos("sink")[:2], 0.01, held, self.style, cz)
        retreat(plan, cz)
        return follow(plan, super().expert(sim, variation), start_open=True).waypoints


LEVEL3_TASKS: tuple[type[Task], ...] = (
    PutBlockInBoxAndClose,
    PutBlockInDrawerAndClose,
    TakeBlockOutOfDrawer,
    TakeBlockFromDrawerAndClose,
    TakeLidFromDrawerAndCloseJar,
    StackCupsThenPressButton,
    PutBlockInBinThenPressButton,
    PutMoneyInSafeAndTurnKnob,
    PutCupInSinkAndTurnTap,
)

__all__ = [
    "LEVEL3_TASKS",
    "PutBlockInBinThenPressButton",
    "PutBlockInBoxAndClose",
    "PutBlockInDrawerAndClose",
    "PutCupInSinkAndTurnTap",
    "PutMoneyInSafeAndTurnKnob",
    "StackCupsThenPressButton",
    "TakeBlockFromDrawerAndClose",
    "TakeBlockOutOfDrawer",
    "TakeLidFromDrawerAndCloseJar",
    "follow",
    "on_site",
    "press_open",
    "retreat",
    "shut_drawer",
]
