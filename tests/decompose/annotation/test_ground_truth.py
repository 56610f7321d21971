"""The ground-truth annotator against hand-written label sequences of expert demos."""

from __future__ import annotations

import pytest

from dr_core.decompose.annotation import Annotator
from dr_core.decompose.annotation.ground_truth import (
    GroundTruthAnnotator,
    annotate_with_ground_truth,
    object_kind,
)
from dr_core.decompose.skills import format_plan, validate_demo

pytest.importorskip("mujoco")

from dr_core.envs import make_env  # noqa: E402
from dr_core.envs.demos import collect_demo  # noqa: E402

PICK = "Reach[{a}], Reach[{a}], Grasp[{a}], Lift[{a}]"
# (task, variation, expected plan) — written by hand from what each expert does.
EXPECTED = [
    ("pick_and_lift", 1, PICK.format(a="green_block")),
    ("pick_up_cup", 0, PICK.format(a="red_cup")),
    (
        "put_block_in_bin",
        0,
        PICK.format(a="red_block") + ", Move[red_block, bin], Insert[red_block, bin], Release[red_block]",
    ),
    (
        "put_block_on_plate",
        1,
        PICK.format(a="green_block")
        + ", Move[green_block, plate], Place[green_block, plate], Release[green_block]",
    ),
    (
        "stack_blocks",
        0,  # red on green
        PICK.format(a="red_block")
        + ", Move[red_block, green_block], Stack[red_block, green_block], Release[red_block]",
    ),
    (
        "stack_cups",
        1,  # blue on green
        PICK.format(a="blue_cup")
        + ", Move[blue_cup, green_cup], Stack[blue_cup, green_cup], Release[blue_cup]",
    ),
    (
        "open_drawer",
        0,
        "Reach[drawer_handle], Reach[drawer_handle], Grasp[drawer_handle], Open[drawer], "
        "Release[drawer_handle]",
    ),
    ("close_drawer", 0, "Reach[drawer_handle], Reach[drawer_handle], Close[drawer]"),
    ("push_buttons", 2, "Reach[blue_button], Press[blue_button]"),
    (
        "push_buttons_in_order",
        1,  # red, then blue
        "Reach[red_button], Press[red_button], Reach[blue_button], Press[blue_button]",
    ),
    ("slide_block_to_color_target", 1, "Reach[red_block], Reach[red_block], Push[red_block, blue_target]"),
    ("turn_tap", 0, "Reach[tap], Reach[tap], Grasp[tap], Turn[tap], Release[tap]"),
    ("close_box", 0, "Reach[box_lid], Reach[box_lid], Close[box_lid]"),
    (
        "put_item_in_drawer",
        0,
        "Reach[drawer_handle], Reach[drawer_handle], Grasp[drawer_handle], Open[drawer], "
        "Release[drawer_handle], "
        "Move[drawer], "
        + PICK.format(a="red_block")
        + ", Move[red_block, drawer], Insert[red_block, drawer], "
        "Release[red_block]",
    ),
]


@pytest.mark.parametrize(("task", "variation", "expected"), EXPECTED, ids=[e[0] for e in EXPECTED])
def test_labels_match_hand_written_sequences(task, variation, expected):
    env = make_env(task, render=False)
    for seed in (0, 1):
        demo = collect_demo(env, seed=seed, variation=variation, cameras=()).demo
        result = annotate_with_ground_truth(demo, env.task.movable_objects)
        assert format_plan(result.demo.skills) == expected, f"{task} seed {seed}"
        assert not result.changes, "ground truth should need no rewrite by the rules"
        assert validate_demo(result.demo, env.task.movable_objects).ok
        assert all(lab.source == "ground_truth" and lab.labeled_at for lab in result.demo.skills)


def test_is_an_annotator_and_reads_kinds_from_names():
    assert isinstance(GroundTruthAnnotator(), Annotator)
    assert object_kind("red_block") == "block"
    assert object_kind("drawer_handle") == "handle"
    assert object_kind("tap") == "tap"


def test_relabels_a_demo_read_back_from_the_store(tmp_path):
    """Works from stored keyframes only: relabelling a stored library gives the same labels."""
    from dr_core.data.store import LibraryMetadata, LibraryStore, TaskMeta
    from dr_core.envs.mujoco import SUITE_BOUNDS_MAX, SUITE_BOUNDS_MIN

    env = make_env("put_block_in_bin", render=False)
    demo = collect_demo(env, seed=5, variation=1, cameras=()).demo
    labelled = annotate_with_ground_truth(demo, env.task.movable_objects).demo
    meta = LibraryMetadata(
        suite="t",
        bounds_min=SUITE_BOUNDS_MIN,
        bounds_max=SUITE_BOUNDS_MAX,
        tasks={"put_block_in_bin": TaskMeta.from_task_info(env.task)},
    )
    with LibraryStore.create(tmp_path / "lib", meta) as store:
        store.add_demo(demo)  # unlabelled
    with LibraryStore.open(tmp_path / "lib") as store:
        back = store.get_demo(demo.id)
        relabelled = annotate_with_ground_truth(back, store.metadata.movable_objects(back.task)).demo
    assert relabelled.skills == labelled.skills


def _verbs_and_plan(task: str, seed: int, variation: int | None = None) -> tuple[list[str], str]:
    env = make_env(task, render=False)
    demo = collect_demo(env, seed=seed, variation=variation, cameras=()).demo
    result = annotate_with_ground_truth(demo, env.task.movable_objects)
    assert validate_demo(result.demo, env.task.movable_objects).ok, task
    return [s.verb for s in result.demo.skills], format_plan(result.demo.skills)


# AGNOSTOS tasks on the suite's generic primitives: the label each one's key motion must get.
PRIMITIVE_LABELS = [
    ("close_fridge", "Close[fridge_door], Close[fridge_door]"),  # the hinged door, vertical axis
    ("close_laptop_lid", "Close[laptop_lid]"),  # the same primitive as a lid
    ("toilet_seat_down", "Close[toilet_seat]"),
    ("lamp_on", "Press[lamp_button]"),
    ("turn_oven_on", "Grasp[oven_knob], Turn[oven_knob], Release[oven_knob]"),
    ("sweep_to_dustpan_of_size", "Sweep[dirt, "),
    ("basketball_in_hoop", "Move[basketball, hoop], Release[basketball]"),  # a drop, not a Place
    ("insert_onto_square_peg", "Grasp[square_ring], Lift[square_ring]"),  # held by one side
    ("take_lid_off_saucepan", "Grasp[saucepan_lid], Lift[saucepan_lid]"),  # a free lid is carried
    ("place_shape_in_shape_sorter", "Insert["),
]


@pytest.mark.parametrize(("task", "fragment"), PRIMITIVE_LABELS, ids=[t for t, _ in PRIMITIVE_LABELS])
def test_labels_of_the_generic_primitives(task, fragment):
    _, plan = _verbs_and_plan(task, seed=0)
    assert fragment in plan, plan


def test_labels_vary_where_real_demos_vary():
    """One or two Reach before a grasp; a drop from the carry height (Move, Release) or a put
    lowered first (Insert, Release), as the expert's per-episode style decides."""
    reaches, endings = set(), set()
    for seed in range(8):
        verbs, _ = _verbs_and_plan("put_rubbish_in_bin", seed)
        reaches.add(verbs[: verbs.index("Grasp")].count("Reach"))
        endings.add(tuple(verbs[-2:]))
    for seed in range(6):
        verbs, _ = _verbs_and_plan("basketball_in_hoop", seed)
        reaches.add(verbs[: verbs.index("Grasp")].count("Reach"))
    assert reaches == {1, 2}
    assert endings == {("Insert", "Release"), ("Move", "Release")}
