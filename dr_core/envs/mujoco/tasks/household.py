"""Pick-and-place tasks of the AGNOSTOS set, each a declaration on :class:`PickPlace`.

A task names its items, its sites (built from a prop by a site constructor), the phrasings of
its instruction and which item goes where per variation; the framework
(:mod:`~dr_core.envs.mujoco.tasks.pick_place_framework`) places, judges and demonstrates it.
"""

from __future__ import annotations

from dr_core.envs.mujoco import objects as O
from dr_core.envs.mujoco import props as P
from dr_core.envs.mujoco.expert import CARRY_Z
from dr_core.envs.mujoco.tasks.base import sample_layout
from dr_core.envs.mujoco.tasks.pick_place_framework import (
    Item,
    PickPlace,
    Site,
    open_box_site,
    platform_site,
    post_site,
    shelf_site,
)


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
    description = "put the lid on the jar of the named colour (the twist is not simulated)"
    items = (Item("jar_lid", "cylinder", (0.03, 0.012), "silver"),)
    sites = (_jar("red"), _jar("green"))
    goals = ((0, 0, 0), (0, 1, 0))
    phrasings = ("close the {site}", "screw the lid on the {site}", "put the lid on the {site}")


class PutGroceriesInCupboard(PickPlace):
    name = "put_groceries_in_cupboard"
    description = "put the named grocery item on the cupboard shelf (an open shelf, reached from above)"
    items = (
        Item("soup_can", "cylinder", (0.024, 0.04), "red"),
        Item("sugar_pack", "box", (0.018, 0.025, 0.035), "white"),
        Item("spam_tin", "box", (0.03, 0.02, 0.022), "blue"),
    )
    sites = (shelf_site("cupboard", 0.07, 0.11, 0.1, "wood", radius=0.13, inner=(0.06, 0.1)),)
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
            lower_first=True,  # lowered over its hole first
            release_above=0.012,
            slots=((0.0, -0.045), (0.0, 0.045)),
        ),
    )
    goals = ((0, 0, 0), (1, 0, 1))
    phrasings = (
        "put the {item} in the shape sorter",
        "drop the {item} into its hole in the sorter",
        "fit the {item} into the shape sorter",
    )


class PutMoneyInSafe(PickPlace):
    name = "put_money_in_safe"
    description = "put the bundle of money into the open safe (top-loading; the shelf choice is dropped)"
    items = (Item("money", "box", (0.035, 0.016, 0.013), "green"),)
    sites = (open_box_site("safe", 0.07, 0.08, 0.09, "dark", radius=0.12, inner=(0.06, 0.07)),)
    phrasings = (
        "put the money in the safe",
        "store the money inside the safe",
        "place the bundle of money in the safe",
    )


class PlaceCups(PickPlace):
    name = "place_cups"
    description = "place one or two cups on the cup holder's pads"
    items = (
        Item("red_cup", "cylinder", (O.CUP_RADIUS, O.CUP_HEIGHT / 2), "red", 0.06),
        Item("blue_cup", "cylinder", (O.CUP_RADIUS, O.CUP_HEIGHT / 2), "blue", 0.06),
    )
    sites = (
        platform_site(
            "cup_holder",
            0.05,
            0.1,
            0.02,
            "wood",
            radius=0.12,
            inner=(0.025, 0.025),
            slots=((0.0, 0.05), (0.0, -0.05)),
        ),
    )
    goals = ((0, 0, 0), (1, 0, 1))
    cumulative = True  # one cup, then two
    variation_phrasings = (
        ("place one cup on the cup holder", "put a cup on the holder", "place 1 cup on the cup holder"),
        ("place two cups on the cup holder", "put both cups on the holder", "place 2 cups on the cup holder"),
    )


class PlaceWineAtRackLocation(PickPlace):
    name = "place_wine_at_rack_location"
    description = "stand the wine bottle at the named slot (left, middle, right) of the rack"
    items = (Item("wine_bottle", "cylinder", (0.024, 0.065), "bottle", 0.1),)
    sites = (
        platform_site(
            "wine_rack",
            0.045,
            0.15,
            0.015,
            "brown",
            radius=0.16,
            inner=(0.025, 0.025),
            slots=((0.0, 0.095), (0.0, 0.0), (0.0, -0.095)),
            slot_words=("left", "middle", "right"),
        ),
    )
    goals = ((0, 0, 0), (0, 0, 1), (0, 0, 2))
    phrasings = (
        "place the wine bottle at the {slot} of the rack",
        "put the wine at the {slot} rack location",
        "stand the bottle in the {slot} slot of the wine rack",
    )


class LightBulbIn(PickPlace):
    name = "light_bulb_in"
    description = "put the bulb of the named colour into the holder (dropped in, not screwed)"
    items = (
        Item("red_bulb", "sphere", (0.021,), "red", 0.04),
        Item("green_bulb", "sphere", (0.021,), "green", 0.04),
    )
    sites = (
        open_box_site(
            "bulb_socket",
            0.032,
            0.032,
            0.045,
            "grey",
            radius=0.06,
            inner=(0.025, 0.025),
            top=0.05,  # a bulb whose centre is below the rim's height counts as in
            lower_first=True,
            release_above=0.055,
        ),
    )
    phrasings = (
        "screw in the {item}",
        "put the {item} in the holder",
        "place the {item} into the lamp socket",
    )


def _peg(colour: str) -> Site:
    return post_site(
        f"{colour}_peg",
        0.012,
        0.07,
        colour,
        foot=0.02,
        radius=0.055,
        ring_fit=(0.02, 0.05),
        release_above=0.02,
        release_over_top=True,
    )


class InsertOntoSquarePeg(PickPlace):
    name = "insert_onto_square_peg"
    description = "put the square ring over the peg of the named colour (grasped by one side)"
    # Grasped by one bar: its centre is 0.041 from the ring's centre (along y).
    items = (
        Item("square_ring", "box", (0.05, 0.05, 0.01), "white", 0.06, ring=(0.05, 0.009), grip=(0.0, 0.041)),
    )
    sites = (_peg("red"), _peg("green"), _peg("blue"))
    goals = ((0, 0, 0), (0, 1, 0), (0, 2, 0))
    phrasings = (
        "put the ring on the {site}",
        "slide the square ring onto the {site}",
        "insert the ring onto the {site}",
    )
    carry_extra = 0.04


class MeatOffGrill(PickPlace):
    name = "meat_off_grill"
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

    # The items start on the grill, not on the table.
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
    description = "slide the toilet roll (a square tube) down over the stand's post"
    items = (Item("toilet_roll", "box", (0.032, 0.032, 0.03), "white", 0.04, ring=(0.033, 0.006)),)
    sites = (
        post_site(
            "roll_stand",
            0.009,
            0.12,
            "silver",
            foot=0.028,
            radius=0.07,
            ring_fit=(0.02, 0.1),
            release_above=0.02,
        ),
    )
    phrasings = (
        "put the toilet roll on the stand",
        "place the roll onto the holder",
        "slide the toilet roll onto the stand",
    )


class PutKnifeOnChoppingBoard(PickPlace):
    name = "put_knife_on_chopping_board"
    description = "put the knife on the chopping board"
    items = (Item("knife", "box", (0.06, 0.01, 0.012), "silver", 0.04),)
    sites = (platform_site("chopping_board", 0.08, 0.07, 0.015, "wood", radius=0.12, inner=(0.05, 0.05)),)
    phrasings = (
        "put the knife on the chopping board",
        "place the knife onto the board",
        "lay the knife on the chopping board",
    )


class PhoneOnBase(PickPlace):
    name = "phone_on_base"
    description = "put the phone on its base"
    items = (Item("phone", "box", (0.035, 0.02, 0.011), "dark", 0.05),)
    sites = (platform_site("phone_base", 0.05, 0.04, 0.02, "grey", radius=0.08, inner=(0.025, 0.025)),)
    phrasings = (
        "put the phone on the base",
        "place the phone back on its base",
        "put the phone on the charging base",
    )


class PutBooksOnBookshelf(PickPlace):
    name = "put_books_on_bookshelf"
    description = "stand the named book on the bookshelf"
    items = (
        Item("red_book", "box", (0.035, 0.02, 0.045), "red"),
        Item("blue_book", "box", (0.035, 0.02, 0.045), "blue"),
    )
    sites = (shelf_site("bookshelf", 0.06, 0.12, 0.08, "wood", radius=0.14, inner=(0.05, 0.1), back_h=0.12),)
    phrasings = ("put the {item} on the bookshelf", "place the {item} onto the shelf", "shelve the {item}")


class PutUmbrellaInUmbrellaStand(PickPlace):
    name = "put_umbrella_in_umbrella_stand"
    description = "put the umbrella (an upright rod) into the stand"
    items = (Item("umbrella", "cylinder", (0.019, 0.07), "purple", 0.05),)
    sites = (
        open_box_site(
            "umbrella_stand",
            0.036,
            0.036,
            0.1,
            "dark",
            radius=0.07,
            inner=(0.025, 0.025),
            lower_first=True,
            release_above=0.02,
        ),
    )
    phrasings = (
        "put the umbrella in the umbrella stand",
        "place the umbrella into its stand",
        "stand the umbrella in the stand",
    )


class PutRubbishInBin(PickPlace):
    name = "put_rubbish_in_bin"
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
    goals = ((0, 0, 0),)  # the tomato stays
    phrasings = ("put the rubbish in the bin", "drop the rubbish into the bin", "throw away the rubbish")


__all__ = [
    "CloseJar",
    "InsertOntoSquarePeg",
    "LightBulbIn",
    "MeatOffGrill",
    "PhoneOnBase",
    "PlaceCups",
    "PlaceShapeInShapeSorter",
    "PlaceWineAtRackLocation",
    "PutBooksOnBookshelf",
    "PutGroceriesInCupboard",
    "PutKnifeOnChoppingBoard",
    "PutMoneyInSafe",
    "PutRubbishInBin",
    "PutToiletRollOnStand",
    "PutUmbrellaInUmbrellaStand",
]
