"""The AGNOSTOS benchmark's task split (task names as RLBench spells them).

Its own module so that both the RLBench env and the RLBench importer read it without
importing each other.
"""

from __future__ import annotations

from dr_core.envs.base import Split
from dr_core.envs.exceptions import UnknownTaskError

AGNOSTOS_SEEN: tuple[str, ...] = (
    "close_jar", "push_buttons", "stack_blocks", "open_drawer", "sweep_to_dustpan_of_size",
    "put_item_in_drawer", "reach_and_drag", "turn_tap", "slide_block_to_color_target",
    "put_groceries_in_cupboard", "place_shape_in_shape_sorter", "put_money_in_safe", "place_cups",
    "place_wine_at_rack_location", "light_bulb_in", "insert_onto_square_peg", "meat_off_grill",
    "stack_cups",
)  # fmt: skip
AGNOSTOS_UNSEEN_L1: tuple[str, ...] = (
    "put_toilet_roll_on_stand", "put_knife_on_chopping_board", "close_fridge", "close_microwave",
    "close_laptop_lid", "phone_on_base", "toilet_seat_down", "lamp_off", "lamp_on",
    "put_books_on_bookshelf", "put_umbrella_in_umbrella_stand", "open_grill", "put_rubbish_in_bin",
)  # fmt: skip
AGNOSTOS_UNSEEN_L2: tuple[str, ...] = (
    "take_usb_out_of_computer", "take_lid_off_saucepan", "take_plate_off_colored_dish_rack",
    "basketball_in_hoop", "scoop_with_spatula", "straighten_rope", "turn_oven_on", "beat_the_buzz",
    "water_plants", "unplug_charger",
)  # fmt: skip
AGNOSTOS_TASKS: tuple[str, ...] = AGNOSTOS_SEEN + AGNOSTOS_UNSEEN_L1 + AGNOSTOS_UNSEEN_L2


def agnostos_split(task: str) -> tuple[Split, int | None]:
    """``("seen", None)``, ``("unseen", 1)`` or ``("unseen", 2)`` for an AGNOSTOS task."""
    if task in AGNOSTOS_SEEN:
        return "seen", None
    if task in AGNOSTOS_UNSEEN_L1:
        return "unseen", 1
    if task in AGNOSTOS_UNSEEN_L2:
        return "unseen", 2
    raise UnknownTaskError(
        f"{task!r} is not an AGNOSTOS task; seen: {', '.join(AGNOSTOS_SEEN)}; level-1 unseen: "
        f"{', '.join(AGNOSTOS_UNSEEN_L1)}; level-2 unseen: {', '.join(AGNOSTOS_UNSEEN_L2)}"
    )


def agnostos_tasks(split: Split | None = None, level: int | None = None) -> tuple[str, ...]:
    """The AGNOSTOS task names: all, a split, or one unseen level (1 or 2)."""
    if level is not None:
        if level not in (1, 2):
            raise UnknownTaskError(f"AGNOSTOS unseen levels are 1 and 2, got {level}")
        return AGNOSTOS_UNSEEN_L1 if level == 1 else AGNOSTOS_UNSEEN_L2
    if split is None:
        return AGNOSTOS_TASKS
    if split == "seen":
        return AGNOSTOS_SEEN
    if split == "unseen":
        return AGNOSTOS_UNSEEN_L1 + AGNOSTOS_UNSEEN_L2
    raise UnknownTaskError(f"split must be 'seen' or 'unseen', got {split!r}")
