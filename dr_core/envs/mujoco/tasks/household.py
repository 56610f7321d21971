"""Pick-and-place tasks of the AGNOSTOS set, built on one data-driven task class.

A :class:`PickPlace` task declares its movable :class:`Item` records and fixed :class:`Site`
receptacles; a variation names which item goes to which site (and slot). The expert picks the
item top-down and puts it on the site's support surface, or drops it into a container. How
it does so varies per episode as real demos do (:func:`draw_style`): one or two Reach
motions before the grasp, and, for containers, lowering before the release (Insert/Place
then Release) or letting go from the carry height (Move then Release).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from dr_core.envs.mujoco import objects as O
from dr_core.envs.mujoco import props as P
from dr_core.envs.mujoco.expert import APPROACH_Z, CARRY_Z, FINGERTIP_BELOW_SITE, Plan
from dr_core.envs.mujoco.tasks.base import REGION_X, REGION_Y, Task, sample_layout

FINGER_CLEAR = 0.005  # fingertips this far above a support surface at the grasp


@dataclass(frozen=True)
class Item:
    """A movable object: a box (hx, hy, hz), cylinder (r, hz) or sphere (r,)."""

    name: str
    shape: str
    size: tuple[float, ...]
    colour: str
    mass: float = 0.05

    @property
    def half(self) -> float:
        return {"box": self.size[-1], "cylinder": self.size[-1], "sphere": self.size[0]}[self.shape]

    @property
    def radius(self) -> float:
        foot = float(np.hypot(*self.size[:2])) if self.shape == "box" else self.size[0]
        return foot + 0.02  # finger clearance

    @property
    def words(self) -> str:
        return self.name.replace("_", " ")

    def spec(self) -> O.ObjectSpec:
        return P.item(self.name, self.shape, self.size, self.colour, self.mass)


@dataclass(frozen=True)
class Site:
    """A fixed receptacle: where an item's bottom rests (``surface``), the half extents an
    item centre must lie within (``inner``), and the slots (xy offsets) items go to."""

    name: str
    make: Callable[[], list[O.ObjectSpec]]
    radius: float
    surface: float
    inner: tuple[float, float]
    top: float = 0.0  # highest point (for the carry height)
    container: bool = False  # success: inside and below ``top``; drops allowed
    release_above: float | None = None  # containers whose walls the fingers cannot enter
    slots: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    slot_words: tuple[str, ...] = ("",)
    band_x: tuple[float, float] | None = None  # tall furniture stands at the back, out of the arm's way

    @property
    def words(self) -> str:
        return self.name.replace("_", " ")


def draw_style(rng: np.random.Generator, container: bool) -> dict[str, Any]:
    """How the expert performs this episode (drawn after the layout, so layouts stay as seeded)."""
    return {
        "reach": int(rng.integers(1, 3)),  # Reach motions before the grasp
        "drop": bool(container and rng.uniform() < 0.5),  # let go from the carry height
        "gap": float(rng.choice([0.006, 0.02])),  # release height above the surface
    }


def grasp_height(top: float, support: float) -> float:
    """Site height for a top-down grasp: just below the item's top, fingertips clear of the
    surface it stands on."""
    return max(top - 0.005, support + FINGERTIP_BELOW_SITE + FINGER_CLEAR)


HOME = (0.3, 0.0, 0.35)  # the env's home pose (dr_core.envs.mujoco.env.HOME_POSITION)


def _clear_descent(sim: Any, item: Item, grasp: Sequence[float], yaw: float) -> bool:
    """Whether a straight move from home to ``grasp`` keeps both fingertips clear of the item
    and of every other object (else the expert reaches in two motions: above, then down)."""
    a, b = np.asarray(HOME, float), np.asarray(grasp, float)
    spread = np.array([-np.sin(yaw), np.cos(yaw)]) * 0.05  # open fingers, either side of the site
    bodies = []
    for name, spec in sim.objects.items():
        if spec.xml == "":
            continue
        p = sim.body_pos(name)
        top = p[2] + item.half if name == item.name else p[2] + (0.06 if spec.free else 0.14)
        bodies.append((name, p[:2], top, item.radius if name == item.name else 0.1))
    for t in np.linspace(0.3, 1.0, 15):
        q = a + t * (b - a)
        tip_z = q[2] - FINGERTIP_BELOW_SITE
        for name, p, top, r in bodies:
            if name == item.name and t > 0.97:
                continue  # the grasp itself
            for side in (spread, -spread):
                if np.linalg.norm(q[:2] + side - p) < r and tip_z < top + 0.01:
                    return False
    return True


def pick(
    plan: Plan,
    sim: Any,
    item: Item,
    style: dict[str, Any],
    support: float = 0.0,
    carry_z: float = CARRY_Z,
    yaw: float = 0.0,
    offset_xy: Sequence[float] = (0.0, 0.0),
) -> float:
    """Reach (once or twice), grasp and lift ``item``; returns the site height above its bottom."""
    p = sim.body_pos(item.name)
    x, y = p[0] + offset_xy[0], p[1] + offset_xy[1]
    gz = grasp_height(p[2] + item.half, support)
    # One Reach (straight to the grasp) only from the start pose: later picks start among
    # placed objects, where a slanted descent could clip them.
    if (
        style.get("reach", 2) == 2
        or plan.position is not None
        or not _clear_descent(sim, item, (x, y, gz), yaw)
    ):
        plan.move((x, y, max(gz + 0.1, APPROACH_Z)), "approach", yaw=yaw)
        plan.move((x, y, gz), "descend")
    else:
        plan.move((x, y, gz), "reach", yaw=yaw)
    plan.gripper(False, "grasp")
    plan.move((x, y, carry_z), "lift")
    return gz - (p[2] - item.half)


def put(
    plan: Plan,
    xy: Sequence[float],
    surface: float,
    held: float,
    style: dict[str, Any],
    carry_z: float,
    release_above: float | None = None,
) -> Plan:
    """Carry over ``xy``, then lower onto ``surface`` (or to ``release_above`` it) and let go;
    with ``style['drop']`` let go from the carry height."""
    plan.move((xy[0], xy[1], carry_z), "carry")
    if not style.get("drop"):
        gap = release_above if release_above is not None else style.get("gap", 0.008)
        plan.move((xy[0], xy[1], surface + gap + held), "lower")
    return plan.gripper(True, "release")


class PickPlace(Task):
    """Put an item on (or in) a site. Subclasses declare items, sites, goals and phrasings."""

    items: ClassVar[tuple[Item, ...]] = ()
    sites: ClassVar[tuple[Site, ...]] = ()
    phrasings: ClassVar[tuple[str, ...]] = ("put the {item} on the {site}",)
    region_x: ClassVar[tuple[float, float]] = REGION_X
    region_y: ClassVar[tuple[float, float]] = REGION_Y
    carry_extra: ClassVar[float] = 0.0

    def __init__(self) -> None:
        self.style: dict[str, Any] = {}

    # -- what goes where ----------------------------------------------------------------------
    def goals(self) -> list[tuple[int, int, int]]:
        """(item index, site index, slot index) per variation: by default each item to site 0."""
        return [(i, 0, 0) for i in range(len(self.items))]

    def goal(self, variation: int) -> tuple[Item, Site, int]:
        i, s, k = self.goals()[variation % len(self.goals())]
        return self.items[i], self.sites[s], k

    def variation_count(self) -> int:
        return len(self.goals())

    def object_specs(self):
        out: list[O.ObjectSpec] = []
        for s in self.sites:
            out += s.make()
        return out + [i.spec() for i in self.items]

    # -- episode ------------------------------------------------------------------------------
    def place_objects(self, sim: Any, rng: np.random.Generator) -> None:
        fixed: list[tuple[float, float, float]] = []
        for s in self.sites:
            if s.band_x is not None:
                p = sample_layout(rng, [s.radius], s.band_x, (-0.12, 0.12), fixed=fixed)[0]
                fixed.append((p[0], p[1], s.radius))
                sim.place_fixed(s.name, (*p, 0.0))
        rest = [s for s in self.sites if s.band_x is None]
        radii = [s.radius for s in rest] + [i.radius for i in self.items]
        xy = sample_layout(rng, radii, self.region_x, self.region_y, fixed=fixed)
        for s, p in zip(rest, xy, strict=False):
            sim.place_fixed(s.name, (*p, 0.0))
        for it, p in zip(self.items, xy[len(rest) :], strict=True):
            sim.place_free(it.name, (*p, it.half))

    def describe(self, variation: int) -> list[str]:
        item, site, k = self.goal(variation)
        slot = site.slot_words[k] if k < len(site.slot_words) else ""
        return [
            t.format(item=item.words, site=site.words, slot=slot).replace("  ", " ") for t in self.phrasings
        ]

    def init_episode(self, sim, rng, variation):
        self.place_objects(sim, rng)
        _, site, _ = self.goal(variation)
        self.style = draw_style(rng, site.container)
        return self.describe(variation)

    # -- success ------------------------------------------------------------------------------
    def slot_xy(self, sim: Any, site: Site, k: int) -> np.ndarray:
        return sim.body_pos(site.name)[:2] + np.asarray(site.slots[k])

    def item_at(self, sim: Any, item: Item, site: Site, k: int) -> bool:
        p = sim.body_pos(item.name)
        c = self.slot_xy(sim, site, k)
        if sim.touching_fingers(item.name):
            return False
        if abs(p[0] - c[0]) > site.inner[0] or abs(p[1] - c[1]) > site.inner[1]:
            return False
        if site.container:
            return bool(p[2] < site.top)
        return bool(abs(p[2] - (site.surface + item.half)) < 0.015)

    def success(self, sim, variation, task_vars):
        item, site, k = self.goal(variation)
        return self.item_at(sim, item, site, k)

    # -- expert -------------------------------------------------------------------------------
    def carry_z(self) -> float:
        tallest = max([s.top for s in self.sites] + [0.0])
        item = max(2 * i.half for i in self.items) if self.items else 0.0
        return max(CARRY_Z, tallest + item + 0.1) + self.carry_extra

    def support_of(self, sim: Any, item: Item) -> float:
        """Height of the surface ``item`` stands on at the start (the table unless overridden)."""
        return 0.0

    def expert(self, sim, variation):
        item, site, k = self.goal(variation)
        plan = Plan(True)
        cz = self.carry_z()
        held = pick(plan, sim, item, self.style, self.support_of(sim, item), cz)
        put(plan, self.slot_xy(sim, site, k), site.surface, held, self.style, cz, site.release_above)
        return plan.waypoints


# == seen (AGNOSTOS) ============================================================================
def _jar(colour: str) -> Site:
    name = f"{colour}_jar"
    return Site(
        name=name,
        make=lambda: [P.fixed(name, P.cyl_geom(f"{name}_geom", 0.035, 0.04, (0, 0, 0.04), colour))],
        radius=0.06,
        surface=0.08,
        inner=(0.012, 0.012),
        top=0.08,
    )


class CloseJar(PickPlace):
    name = "close_jar"
    split = "seen"
    rlbench_name = "close_jar"
    description = "put the lid on the jar of the named colour (the twist is not simulated)"
    items = (Item("jar_lid", "cylinder", (0.03, 0.012), "silver"),)
    sites = (_jar("red"), _jar("green"))
    phrasings = ("close the {site}", "screw the lid on the {site}", "put the lid on the {site}")

    def goals(self):
        return [(0, 0, 0), (0, 1, 0)]


class PutGroceriesInCupboard(PickPlace):
    name = "put_groceries_in_cupboard"
    split = "seen"
    rlbench_name = "put_groceries_in_cupboard"
    description = "put the named grocery item on the cupboard shelf (an open shelf, reached from above)"
    items = (
        Item("soup_can", "cylinder", (0.024, 0.04), "red"),
        Item("sugar_pack", "box", (0.018, 0.025, 0.035), "white"),
        Item("spam_tin", "box", (0.03, 0.02, 0.022), "blue"),
    )
    sites = (
        Site(
            name="cupboard",
            make=lambda: [P.shelf("cupboard", 0.07, 0.11, 0.1, "wood")],
            radius=0.13,
            surface=0.1,
            inner=(0.06, 0.1),
            top=0.2,
            band_x=(0.6, 0.64),
        ),
    )
    phrasings = (
        "put the {item} in the cupboard",
        "move the {item} into the cupboard",
        "pick up the {item} and put it away in the cupboard",
    )


def _sorter() -> list[O.ObjectSpec]:
    hx, hy, h, hole, c = 0.07, 0.09, 0.06, 0.029, "purple"
    g = [P.box_geom("shape_sorter_floor", (hx, hy, 0.005), (0, 0, 0.005), c)]
    for i, (half, pos) in enumerate(
        [
            ((0.005, hy, h / 2), (hx - 0.005, 0, h / 2)),
            ((0.005, hy, h / 2), (-hx + 0.005, 0, h / 2)),
            ((hx, 0.005, h / 2), (0, hy - 0.005, h / 2)),
            ((hx, 0.005, h / 2), (0, -hy + 0.005, h / 2)),
        ]
    ):
        g.append(P.box_geom(f"shape_sorter_wall{i}", half, pos, c))
    t = 0.004
    z = h - t
    sx = (hx - hole) / 2
    g.append(P.box_geom("shape_sorter_top0", (sx, hy, t), (hole + sx, 0, z), c))
    g.append(P.box_geom("shape_sorter_top1", (sx, hy, t), (-hole - sx, 0, z), c))
    # Between and beside the two holes (centres y = +-0.045).
    for i, (y0, y1) in enumerate([(-hy, -0.045 - hole), (-0.045 + hole, 0.045 - hole), (0.045 + hole, hy)]):
        g.append(P.box_geom(f"shape_sorter_mid{i}", (hole, (y1 - y0) / 2, t), (0, (y0 + y1) / 2, z), c))
    return [P.fixed("shape_sorter", "".join(g))]


class PlaceShapeInShapeSorter(PickPlace):
    name = "place_shape_in_shape_sorter"
    split = "seen"
    rlbench_name = "place_shape_in_shape_sorter"
    description = "drop the named shape through its hole in the shape sorter"
    items = (
        Item("cube_shape", "box", (0.019, 0.019, 0.019), "yellow"),
        Item("cylinder_shape", "cylinder", (0.02, 0.019), "orange"),
    )
    sites = (
        Site(
            name="shape_sorter",
            make=_sorter,
            radius=0.13,
            surface=0.06,
            inner=(0.03, 0.03),
            top=0.06,
            container=True,
            release_above=0.012,
            slots=((0.0, -0.045), (0.0, 0.045)),
        ),
    )
    phrasings = (
        "put the {item} in the shape sorter",
        "drop the {item} into its hole in the sorter",
        "fit the {item} into the shape sorter",
    )

    def goals(self):
        return [(0, 0, 0), (1, 0, 1)]

    def init_episode(self, sim, rng, variation):
        out = super().init_episode(sim, rng, variation)
        self.style["drop"] = False  # always lowered over the hole first
        return out


class PutMoneyInSafe(PickPlace):
    name = "put_money_in_safe"
    split = "seen"
    rlbench_name = "put_money_in_safe"
    description = "put the bundle of money into the open safe (top-loading; the shelf choice is dropped)"
    items = (Item("money", "box", (0.035, 0.016, 0.013), "green"),)
    sites = (
        Site(
            name="safe",
            make=lambda: [P.open_box("safe", 0.07, 0.08, 0.09, "dark")],
            radius=0.12,
            surface=0.01,
            inner=(0.06, 0.07),
            top=0.09,
            container=True,
        ),
    )
    phrasings = (
        "put the money in the safe",
        "store the money inside the safe",
        "place the bundle of money in the safe",
    )


class PlaceCups(PickPlace):
    name = "place_cups"
    split = "seen"
    rlbench_name = "place_cups"
    description = "place one or two cups on the cup holder's pads"
    items = (
        Item("red_cup", "cylinder", (O.CUP_RADIUS, O.CUP_HEIGHT / 2), "red", 0.06),
        Item("blue_cup", "cylinder", (O.CUP_RADIUS, O.CUP_HEIGHT / 2), "blue", 0.06),
    )
    sites = (
        Site(
            name="cup_holder",
            make=lambda: [P.platform("cup_holder", 0.05, 0.1, 0.02, "wood")],
            radius=0.12,
            surface=0.02,
            inner=(0.025, 0.025),
            top=0.02,
            slots=((0.0, 0.05), (0.0, -0.05)),
        ),
    )

    def variation_count(self):
        return 2

    def describe(self, variation):
        if variation == 0:
            return [
                "place one cup on the cup holder",
                "put a cup on the holder",
                "place 1 cup on the cup holder",
            ]
        return [
            "place two cups on the cup holder",
            "put both cups on the holder",
            "place 2 cups on the cup holder",
        ]

    def success(self, sim, variation, task_vars):
        n = 1 if variation == 0 else 2
        site = self.sites[0]
        return all(self.item_at(sim, self.items[i], site, i) for i in range(n))

    def expert(self, sim, variation):
        plan = Plan(True)
        cz = self.carry_z()
        for i in range(1 if variation == 0 else 2):
            if i:  # up and clear of the placed cup before heading for the next
                plan.move((*plan.position[:2], cz), "retreat")
            held = pick(plan, sim, self.items[i], self.style, 0.0, cz)
            put(plan, self.slot_xy(sim, self.sites[0], i), self.sites[0].surface, held, self.style, cz)
        return plan.waypoints


class PlaceWineAtRackLocation(PickPlace):
    name = "place_wine_at_rack_location"
    split = "seen"
    rlbench_name = "place_wine_at_rack_location"
    description = "stand the wine bottle at the named slot (left, middle, right) of the rack"
    items = (Item("wine_bottle", "cylinder", (0.024, 0.065), "bottle", 0.1),)
    sites = (
        Site(
            name="wine_rack",
            make=lambda: [P.platform("wine_rack", 0.045, 0.15, 0.015, "brown")],
            radius=0.16,
            surface=0.015,
            inner=(0.025, 0.025),
            top=0.015,
            slots=((0.0, 0.095), (0.0, 0.0), (0.0, -0.095)),
            slot_words=("left", "middle", "right"),
        ),
    )
    phrasings = (
        "place the wine bottle at the {slot} of the rack",
        "put the wine at the {slot} rack location",
        "stand the bottle in the {slot} slot of the wine rack",
    )

    def goals(self):
        return [(0, 0, k) for k in range(3)]


def _holder() -> list[O.ObjectSpec]:
    return [P.open_box("bulb_socket", 0.032, 0.032, 0.045, "grey", base=0.0)]


class LightBulbIn(PickPlace):
    name = "light_bulb_in"
    split = "seen"
    rlbench_name = "light_bulb_in"
    description = "put the bulb of the named colour into the holder (dropped in, not screwed)"
    items = (
        Item("red_bulb", "sphere", (0.021,), "red", 0.04),
        Item("green_bulb", "sphere", (0.021,), "green", 0.04),
    )
    sites = (
        Site(
            name="bulb_socket",
            make=_holder,
            radius=0.06,
            surface=0.01,
            inner=(0.025, 0.025),
            top=0.05,
            container=True,
            release_above=0.055,
        ),
    )
    phrasings = (
        "screw in the {item}",
        "put the {item} in the holder",
        "place the {item} into the lamp socket",
    )

    def init_episode(self, sim, rng, variation):
        out = super().init_episode(sim, rng, variation)
        self.style["drop"] = False
        return out


def _peg(colour: str) -> Site:
    name = f"{colour}_peg"
    return Site(
        name=name,
        make=lambda: [P.post(name, 0.012, 0.07, colour, foot=0.02)],
        radius=0.055,
        surface=0.008,
        inner=(0.012, 0.012),
        top=0.07,
        container=True,
        release_above=0.075,
    )


class InsertOntoSquarePeg(PickPlace):
    name = "insert_onto_square_peg"
    split = "seen"
    rlbench_name = "insert_onto_square_peg"
    description = "put the square ring over the peg of the named colour (grasped by one side)"
    items = (Item("square_ring", "box", (0.05, 0.05, 0.01), "white", 0.06),)
    sites = (_peg("red"), _peg("green"), _peg("blue"))
    phrasings = (
        "put the ring on the {site}",
        "slide the square ring onto the {site}",
        "insert the ring onto the {site}",
    )
    carry_extra = 0.04
    grip_offset = 0.041  # the grasped bar's centre from the ring's centre (along y)

    def goals(self):
        return [(0, s, 0) for s in range(3)]

    def object_specs(self):
        out: list[O.ObjectSpec] = []
        for s in self.sites:
            out += s.make()
        return [*out, P.square_ring("square_ring", 0.05, 0.009, 0.01, "white")]

    def init_episode(self, sim, rng, variation):
        out = super().init_episode(sim, rng, variation)
        self.style["drop"] = False
        return out

    def success(self, sim, variation, task_vars):
        _, site, _ = self.goal(variation)
        p, c = sim.body_pos("square_ring"), sim.body_pos(site.name)
        return bool(
            np.linalg.norm(p[:2] - c[:2]) < 0.02 and p[2] < 0.05 and not sim.touching_fingers("square_ring")
        )

    def expert(self, sim, variation):
        item, site, _ = self.goal(variation)
        plan = Plan(True)
        cz = self.carry_z()
        off = (0.0, self.grip_offset)
        held = pick(plan, sim, item, self.style, 0.0, cz, offset_xy=off)
        c = sim.body_pos(site.name)[:2] + np.array(off)
        put(plan, c, site.top, held, self.style, cz, release_above=0.02)
        return plan.waypoints


class MeatOffGrill(PickPlace):
    name = "meat_off_grill"
    split = "seen"
    rlbench_name = "meat_off_grill"
    description = "take the named meat off the grill and put it on the plate"
    items = (
        Item("chicken", "cylinder", (0.02, 0.03), "cream"),
        Item("steak", "box", (0.02, 0.028, 0.03), "brown"),
    )
    sites = (
        Site(
            name="plate",
            make=lambda: [O.plate()],
            radius=O.PLATE_RADIUS + 0.01,
            surface=O.PLATE_HEIGHT,
            inner=(0.045, 0.045),
            top=O.PLATE_HEIGHT,
        ),
    )
    phrasings = (
        "take the {item} off the grill",
        "put the {item} from the grill on the plate",
        "move the {item} off the grill onto the plate",
    )
    GRILL_TOP = 0.04

    def object_specs(self):
        return [P.platform("grill", 0.075, 0.1, self.GRILL_TOP, "dark"), *super().object_specs()]

    def place_objects(self, sim, rng):
        g, pl = sample_layout(rng, [0.13, O.PLATE_RADIUS + 0.02], (0.4, 0.6), (-0.2, 0.2))
        sim.place_fixed("grill", (*g, 0.0))
        sim.place_fixed("plate", (*pl, 0.0))
        for it, dy in zip(self.items, (0.055, -0.055), strict=True):
            sim.place_free(it.name, (g[0] + rng.uniform(-0.02, 0.02), g[1] + dy, self.GRILL_TOP + it.half))

    def support_of(self, sim, item):
        return self.GRILL_TOP

    def carry_z(self):
        return CARRY_Z


# == unseen Level-1 =============================================================================
class PutToiletRollOnStand(PickPlace):
    name = "put_toilet_roll_on_stand"
    split = "unseen"
    level = 1
    rlbench_name = "put_toilet_roll_on_stand"
    description = "slide the toilet roll (a square tube) down over the stand's post"
    items = (Item("toilet_roll", "box", (0.032, 0.032, 0.03), "white", 0.04),)
    sites = (
        Site(
            name="roll_stand",
            make=lambda: [P.post("roll_stand", 0.009, 0.12, "silver", foot=0.028)],
            radius=0.07,
            surface=0.008,
            inner=(0.015, 0.015),
            top=0.12,
            container=True,
            release_above=0.02,
        ),
    )
    phrasings = (
        "put the toilet roll on the stand",
        "place the roll onto the holder",
        "slide the toilet roll onto the stand",
    )

    def object_specs(self):
        return [*self.sites[0].make(), P.square_ring("toilet_roll", 0.033, 0.006, 0.03, "white", 0.04)]

    def init_episode(self, sim, rng, variation):
        out = super().init_episode(sim, rng, variation)
        self.style["drop"] = False
        return out

    def success(self, sim, variation, task_vars):
        p, c = sim.body_pos("toilet_roll"), sim.body_pos("roll_stand")
        return bool(
            np.linalg.norm(p[:2] - c[:2]) < 0.02 and p[2] < 0.1 and not sim.touching_fingers("toilet_roll")
        )


class PutKnifeOnChoppingBoard(PickPlace):
    name = "put_knife_on_chopping_board"
    split = "unseen"
    level = 1
    rlbench_name = "put_knife_on_chopping_board"
    description = "put the knife on the chopping board"
    items = (Item("knife", "box", (0.06, 0.01, 0.012), "silver", 0.04),)
    sites = (
        Site(
            name="chopping_board",
            make=lambda: [P.platform("chopping_board", 0.08, 0.07, 0.015, "wood")],
            radius=0.12,
            surface=0.015,
            inner=(0.05, 0.05),
            top=0.015,
        ),
    )
    phrasings = (
        "put the knife on the chopping board",
        "place the knife onto the board",
        "lay the knife on the chopping board",
    )


class PhoneOnBase(PickPlace):
    name = "phone_on_base"
    split = "unseen"
    level = 1
    rlbench_name = "phone_on_base"
    description = "put the phone on its base"
    items = (Item("phone", "box", (0.035, 0.02, 0.011), "dark", 0.05),)
    sites = (
        Site(
            name="phone_base",
            make=lambda: [P.platform("phone_base", 0.05, 0.04, 0.02, "grey")],
            radius=0.08,
            surface=0.02,
            inner=(0.025, 0.025),
            top=0.02,
        ),
    )
    phrasings = (
        "put the phone on the base",
        "place the phone back on its base",
        "put the phone on the charging base",
    )


class PutBooksOnBookshelf(PickPlace):
    name = "put_books_on_bookshelf"
    split = "unseen"
    level = 1
    rlbench_name = "put_books_on_bookshelf"
    description = "stand the named book on the bookshelf"
    items = (
        Item("red_book", "box", (0.035, 0.02, 0.045), "red"),
        Item("blue_book", "box", (0.035, 0.02, 0.045), "blue"),
    )
    sites = (
        Site(
            name="bookshelf",
            make=lambda: [P.shelf("bookshelf", 0.06, 0.12, 0.08, "wood", back_h=0.12)],
            radius=0.14,
            surface=0.08,
            inner=(0.05, 0.1),
            top=0.2,
            band_x=(0.6, 0.64),
        ),
    )
    phrasings = ("put the {item} on the bookshelf", "place the {item} onto the shelf", "shelve the {item}")


class PutUmbrellaInUmbrellaStand(PickPlace):
    name = "put_umbrella_in_umbrella_stand"
    split = "unseen"
    level = 1
    rlbench_name = "put_umbrella_in_umbrella_stand"
    description = "put the umbrella (an upright rod) into the stand"
    items = (Item("umbrella", "cylinder", (0.019, 0.07), "purple", 0.05),)
    sites = (
        Site(
            name="umbrella_stand",
            make=lambda: [P.open_box("umbrella_stand", 0.036, 0.036, 0.1, "dark")],
            radius=0.07,
            surface=0.01,
            inner=(0.025, 0.025),
            top=0.1,
            container=True,
            release_above=0.02,
        ),
    )
    phrasings = (
        "put the umbrella in the umbrella stand",
        "place the umbrella into its stand",
        "stand the umbrella in the stand",
    )

    def init_episode(self, sim, rng, variation):
        out = super().init_episode(sim, rng, variation)
        self.style["drop"] = False
        return out


class PutRubbishInBin(PickPlace):
    name = "put_rubbish_in_bin"
    split = "unseen"
    level = 1
    rlbench_name = "put_rubbish_in_bin"
    description = "put the rubbish (not the tomato) into the bin"
    items = (
        Item("rubbish", "box", (0.018, 0.018, 0.016), "grey", 0.03),
        Item("tomato", "sphere", (0.022,), "red", 0.04),
    )
    sites = (
        Site(
            name="bin",
            make=lambda: [O.bin_()],
            radius=O.BIN_HALF * 1.42,
            surface=0.01,
            inner=(O.BIN_HALF - 0.01, O.BIN_HALF - 0.01),
            top=O.BIN_WALL_HEIGHT,
            container=True,
        ),
    )
    phrasings = ("put the rubbish in the bin", "drop the rubbish into the bin", "throw away the rubbish")

    def goals(self):
        return [(0, 0, 0)]
