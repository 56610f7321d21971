"""The pick-and-place framework: items, sites and the one task class the declarations run on.

A :class:`PickPlace` task declares its movable :class:`Item` records and fixed :class:`Site`
receptacles; a variation names which item goes to which site (and slot). The expert picks the
item top-down and puts it on the site's support surface, or drops it into a container. How
it does so varies per episode as real demos do (:func:`draw_style`): one or two Reach
motions before the grasp, and, for containers, lowering before the release (Insert/Place
then Release) or letting go from the carry height (Move then Release).

The site constructors (:func:`platform_site`, :func:`shelf_site`, :func:`open_box_site`,
:func:`post_site`) build the prop and read its support surface and top from its dimensions;
the footprint ``radius`` and the success tolerance ``inner`` stay declared per task.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from dr_core.envs.exceptions import EnvError
from dr_core.envs.mujoco import objects as O
from dr_core.envs.mujoco import props as P
from dr_core.envs.mujoco.expert import APPROACH_Z, CARRY_Z, FINGERTIP_BELOW_SITE, WaypointPlan
from dr_core.envs.mujoco.tasks.base import REGION_X, REGION_Y, Task, sample_layout

FINGER_CLEAR = 0.005  # fingertips this far above a support surface at the grasp
BACK_BAND_X = (0.6, 0.64)  # tall furniture stands at the back, out of the arm's way
HOME = (0.3, 0.0, 0.35)  # the env's home pose (dr_core.envs.mujoco.env.HOME_POSITION)

Goal = tuple[int, int, int]  # (item index, site index, slot index)


@dataclass(frozen=True)
class Item:
    """A movable object: a box (hx, hy, hz), cylinder (r, hz) or sphere (r,).

    ``ring`` (outer half-size, bar half-width) draws a box as a square frame of the same
    height (a ring or a roll); ``grip`` is where the fingers close, from the item's centre."""

    name: str
    shape: str
    size: tuple[float, ...]
    colour: str
    mass: float = 0.05
    ring: tuple[float, float] | None = None
    grip: tuple[float, float] = (0.0, 0.0)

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
        if self.ring is not None:
            outer, bar = self.ring
            return P.square_ring(self.name, outer, bar, self.size[-1], self.colour, self.mass)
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
    lower_first: bool = False  # an opening the item must be lowered into: never dropped
    release_above: float | None = None  # containers whose walls the fingers cannot enter
    release_from: float | None = None  # the height ``release_above`` counts from (else surface)
    ring_fit: tuple[float, float] | None = None  # a ring over a post (centre within, below): not inner
    slots: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
    slot_words: tuple[str, ...] = ("",)
    band_x: tuple[float, float] | None = None  # placed first, in this x band (tall furniture)

    @property
    def words(self) -> str:
        return self.name.replace("_", " ")


# -- sites from props ---------------------------------------------------------------------------
def platform_site(
    name: str,
    hx: float,
    hy: float,
    height: float,
    colour: str,
    *,
    radius: float,
    inner: tuple[float, float],
    slots: tuple[tuple[float, float], ...] = ((0.0, 0.0),),
    slot_words: tuple[str, ...] = ("",),
) -> Site:
    """A solid block (:func:`props.platform`) whose top is the support surface."""
    return Site(
        name=name,
        make=lambda: [P.platform(name, hx, hy, height, colour)],
        radius=radius,
        surface=height,
        inner=inner,
        top=height,
        slots=slots,
        slot_words=slot_words,
    )


def shelf_site(
    name: str,
    hx: float,
    hy: float,
    height: float,
    colour: str,
    *,
    radius: float,
    inner: tuple[float, float],
    back_h: float = 0.1,
) -> Site:
    """A raised shelf (:func:`props.shelf`) at the back of the table; its back panel is the top."""
    return Site(
        name=name,
        make=lambda: [P.shelf(name, hx, hy, height, colour, back_h=back_h)],
        radius=radius,
        surface=height,
        inner=inner,
        top=height + back_h,
        band_x=BACK_BAND_X,
    )


def open_box_site(
    name: str,
    hx: float,
    hy: float,
    wall_h: float,
    colour: str,
    *,
    radius: float,
    inner: tuple[float, float],
    top: float | None = None,
    lower_first: bool = False,
    release_above: float | None = None,
) -> Site:
    """A container (:func:`props.open_box`): items rest on its floor and count as in while below
    ``top`` (the wall height unless given)."""
    return Site(
        name=name,
        make=lambda: [P.open_box(name, hx, hy, wall_h, colour)],
        radius=radius,
        surface=0.01,  # the floor's top
        inner=inner,
        top=wall_h if top is None else top,
        container=True,
        lower_first=lower_first,
        release_above=release_above,
    )


def post_site(
    name: str,
    half: float,
    height: float,
    colour: str,
    *,
    foot: float,
    radius: float,
    ring_fit: tuple[float, float],
    release_above: float,
    release_over_top: bool = False,
) -> Site:
    """A vertical post on a foot (:func:`props.post`) that a ring slides over: the ring rests
    on the foot and is let go ``release_above`` the foot, or above the post's top with
    ``release_over_top`` (a short peg the ring falls down)."""
    foot_h = 0.008
    return Site(
        name=name,
        make=lambda: [P.post(name, half, height, colour, foot=foot, foot_h=foot_h)],
        radius=radius,
        surface=foot_h,
        inner=(half, half),
        top=height,
        container=True,
        lower_first=True,
        release_above=release_above,
        release_from=height if release_over_top else None,
        ring_fit=ring_fit,
    )


# -- the expert's motions -----------------------------------------------------------------------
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
    plan: WaypointPlan,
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
    plan: WaypointPlan,
    xy: Sequence[float],
    surface: float,
    held: float,
    style: dict[str, Any],
    carry_z: float,
    release_above: float | None = None,
) -> WaypointPlan:
    """Carry over ``xy``, then lower onto ``surface`` (or to ``release_above`` it) and let go;
    with ``style['drop']`` let go from the carry height."""
    plan.move((xy[0], xy[1], carry_z), "carry")
    if not style.get("drop"):
        gap = release_above if release_above is not None else style.get("gap", 0.008)
        plan.move((xy[0], xy[1], surface + gap + held), "lower")
    return plan.gripper(True, "release")


# -- the task -----------------------------------------------------------------------------------
class PickPlace(Task):
    """Put an item on (or in) a site. Subclasses declare items, sites, goals and phrasings.

    ``goals`` lists one (item, site, slot) per variation (empty: each item to site 0); with
    ``cumulative`` variation ``v`` places goals ``0..v`` in turn. ``variation_phrasings``
    gives a variation's instructions outright where ``phrasings`` cannot name it."""

    items: ClassVar[tuple[Item, ...]] = ()
    sites: ClassVar[tuple[Site, ...]] = ()
    goals: ClassVar[tuple[Goal, ...]] = ()
    cumulative: ClassVar[bool] = False
    phrasings: ClassVar[tuple[str, ...]] = ("put the {item} on the {site}",)
    variation_phrasings: ClassVar[tuple[tuple[str, ...], ...]] = ()
    region_x: ClassVar[tuple[float, float]] = REGION_X
    region_y: ClassVar[tuple[float, float]] = REGION_Y
    carry_extra: ClassVar[float] = 0.0

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        for i, s, k in cls.goals:
            if not (0 <= i < len(cls.items) and 0 <= s < len(cls.sites) and 0 <= k < len(cls.sites[s].slots)):
                raise EnvError(
                    f"{cls.__name__}: goal {(i, s, k)} is out of range; items 0..{len(cls.items) - 1}, "
                    f"sites 0..{len(cls.sites) - 1}, slots of each site from 0"
                )

    def __init__(self) -> None:
        self.style: dict[str, Any] = {}

    # -- what goes where ----------------------------------------------------------------------
    def goal_table(self) -> tuple[Goal, ...]:
        return self.goals or tuple((i, 0, 0) for i in range(len(self.items)))

    def goal(self, variation: int) -> tuple[Item, Site, int]:
        table = self.goal_table()
        i, s, k = table[variation % len(table)]
        return self.items[i], self.sites[s], k

    def placements(self, variation: int) -> list[tuple[Item, Site, int]]:
        """What the expert puts where in this variation, in order."""
        if not self.cumulative:
            return [self.goal(variation)]
        return [self.goal(v) for v in range(variation % len(self.goal_table()) + 1)]

    def variation_count(self) -> int:
        return len(self.goal_table())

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
        if self.variation_phrasings:
            return list(self.variation_phrasings[variation % len(self.variation_phrasings)])
        item, site, k = self.goal(variation)
        slot = site.slot_words[k] if k < len(site.slot_words) else ""
        return [
            t.format(item=item.words, site=site.words, slot=slot).replace("  ", " ") for t in self.phrasings
        ]

    def init_episode(self, sim, rng, variation):
        self.place_objects(sim, rng)
        _, site, _ = self.goal(variation)
        self.style = draw_style(rng, site.container)
        if site.lower_first:
            self.style["drop"] = False
        return self.describe(variation)

    # -- success ------------------------------------------------------------------------------
    def slot_xy(self, sim: Any, site: Site, k: int) -> np.ndarray:
        return sim.body_pos(site.name)[:2] + np.asarray(site.slots[k])

    def item_at(self, sim: Any, item: Item, site: Site, k: int) -> bool:
        p = sim.body_pos(item.name)
        c = self.slot_xy(sim, site, k)
        if sim.touching_fingers(item.name):
            return False
        if site.ring_fit is not None:
            centre_tol, below = site.ring_fit
            return bool(np.linalg.norm(p[:2] - c) < centre_tol and p[2] < below)
        if abs(p[0] - c[0]) > site.inner[0] or abs(p[1] - c[1]) > site.inner[1]:
            return False
        if site.container:
            return bool(p[2] < site.top)
        return bool(abs(p[2] - (site.surface + item.half)) < 0.015)

    def success(self, sim, variation, task_vars):
        return all(self.item_at(sim, item, site, k) for item, site, k in self.placements(variation))

    # -- expert -------------------------------------------------------------------------------
    def carry_z(self) -> float:
        tallest = max([s.top for s in self.sites] + [0.0])
        item = max(2 * i.half for i in self.items) if self.items else 0.0
        return max(CARRY_Z, tallest + item + 0.1) + self.carry_extra

    def support_of(self, sim: Any, item: Item) -> float:
        """Height of the surface ``item`` stands on at the start (the table unless overridden)."""
        return 0.0

    def expert(self, sim, variation):
        plan = WaypointPlan(True)
        cz = self.carry_z()
        for n, (item, site, k) in enumerate(self.placements(variation)):
            if n:  # up and clear of the placed item before heading for the next
                plan.move((*plan.position[:2], cz), "retreat")
            held = pick(plan, sim, item, self.style, self.support_of(sim, item), cz, offset_xy=item.grip)
            xy = self.slot_xy(sim, site, k) + np.asarray(item.grip)
            base = site.surface if site.release_from is None else site.release_from
            put(plan, xy, base, held, self.style, cz, site.release_above)
        return plan.waypoints


__all__ = [
    "Goal",
    "Item",
    "PickPlace",
    "Site",
    "draw_style",
    "grasp_height",
    "open_box_site",
    "pick",
    "platform_site",
    "post_site",
    "put",
    "shelf_site",
]
