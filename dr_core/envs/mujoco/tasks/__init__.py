"""The task registry of the suite: each task with its split (seen / unseen) and level.

Mirrors AGNOSTOS (docs/tasks.md has one row per AGNOSTOS task): the **seen** tasks form the
library; **Level-1** unseen tasks reuse seen motion patterns on novel objects or goals;
**Level-2** unseen tasks compose seen skills anew. A task that shares a name with AGNOSTOS has
its split and level; the suite's extra tasks follow them. **Level-3** ("compositional") unseen
tasks are the suite's own: each chains two or three seen tasks' patterns in one episode, so no
one seen task's demos hold its plan (split ``unseen_l3``; the AGNOSTOS ``unseen`` split stays
Level 1 and 2). Reading the registry needs no mujoco.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence

from dr_core.envs.base import TaskInfo
from dr_core.envs.exceptions import UnknownTaskError
from dr_core.envs.mujoco.tasks.appliances import (
    CloseFridge,
    CloseLaptopLid,
    CloseMicrowave,
    LampOff,
    LampOn,
    ToiletSeatDown,
    TurnOvenOn,
)
from dr_core.envs.mujoco.tasks.articulated import (
    CloseBox,
    CloseDrawer,
    OpenDrawer,
    PushButtons,
    PushButtonsInOrder,
    PutItemInDrawer,
    TurnTap,
)
from dr_core.envs.mujoco.tasks.base import Task
from dr_core.envs.mujoco.tasks.composite import (
    BasketballInHoop,
    BeatTheBuzz,
    TakeLidOffSaucepan,
    TakePlateOffColoredDishRack,
    TakeUsbOutOfComputer,
    UnplugCharger,
)
from dr_core.envs.mujoco.tasks.compositional import LEVEL3_TASKS
from dr_core.envs.mujoco.tasks.household import (
    CloseJar,
    InsertOntoSquarePeg,
    LightBulbIn,
    MeatOffGrill,
    PhoneOnBase,
    PlaceCups,
    PlaceShapeInShapeSorter,
    PlaceWineAtRackLocation,
    PutBooksOnBookshelf,
    PutGroceriesInCupboard,
    PutKnifeOnChoppingBoard,
    PutMoneyInSafe,
    PutRubbishInBin,
    PutToiletRollOnStand,
    PutUmbrellaInUmbrellaStand,
)
from dr_core.envs.mujoco.tasks.pick_place import (
    PickAndLift,
    PickUpCup,
    PutBlockInBin,
    PutBlockOnPlate,
    PutCupInBin,
    PutTwoBlocksInBin,
    SlideBlockToColorTarget,
    SlideCupToColorTarget,
    StackBlocks,
    StackCups,
)
from dr_core.envs.mujoco.tasks.pushing import ReachAndDrag, SweepToDustpanOfSize

# AGNOSTOS order within each split (FACTS.md), then the suite's own extra tasks.
_TASK_CLASSES: tuple[type[Task], ...] = (
    # seen: the 18 AGNOSTOS seen tasks
    CloseJar,
    PushButtons,
    StackBlocks,
    OpenDrawer,
    SweepToDustpanOfSize,
    PutItemInDrawer,
    ReachAndDrag,
    TurnTap,
    SlideBlockToColorTarget,
    PutGroceriesInCupboard,
    PlaceShapeInShapeSorter,
    PutMoneyInSafe,
    PlaceCups,
    PlaceWineAtRackLocation,
    LightBulbIn,
    InsertOntoSquarePeg,
    MeatOffGrill,
    StackCups,
    # seen: extra
    PickAndLift,
    PutBlockInBin,
    CloseBox,
    # unseen, Level-1: AGNOSTOS (open_grill omitted, see docs/tasks.md)
    PutToiletRollOnStand,
    PutKnifeOnChoppingBoard,
    CloseFridge,
    CloseMicrowave,
    CloseLaptopLid,
    PhoneOnBase,
    ToiletSeatDown,
    LampOff,
    LampOn,
    PutBooksOnBookshelf,
    PutUmbrellaInUmbrellaStand,
    PutRubbishInBin,
    # unseen, Level-1: extra
    CloseDrawer,
    PutBlockOnPlate,
    PutCupInBin,
    PickUpCup,
    SlideCupToColorTarget,
    # unseen, Level-2: AGNOSTOS (scoop_with_spatula, straighten_rope, water_plants omitted)
    TakeUsbOutOfComputer,
    TakeLidOffSaucepan,
    TakePlateOffColoredDishRack,
    BasketballInHoop,
    TurnOvenOn,
    BeatTheBuzz,
    UnplugCharger,
    # unseen, Level-2: extra
    PushButtonsInOrder,
    PutTwoBlocksInBin,
    # unseen, Level-3: compositional (in compositional.py's order)
    *LEVEL3_TASKS,
)
TASKS: dict[str, type[Task]] = {cls.name: cls for cls in _TASK_CLASSES}
SPLITS = ("seen", "unseen", "unseen_l1", "unseen_l2", "unseen_l3", "all")


def task_names(split: str = "all") -> list[str]:
    """Task names of a split: seen, unseen (Levels 1 and 2, as AGNOSTOS), unseen_l1, unseen_l2,
    unseen_l3 or all (registry order)."""
    if split not in SPLITS:
        raise UnknownTaskError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    out = []
    for cls in _TASK_CLASSES:
        if (
            split == "all"
            or (cls.split == split and cls.level != 3)
            or (split == f"unseen_l{cls.level}" and cls.split == "unseen")
        ):
            out.append(cls.name)
    return out


def menu_task_names() -> list[str]:
    """Every task, the unseen ones first (Levels 1, 2, then 3) and the seen ones after: the
    order a task picker lists them in."""
    return task_names("unseen") + task_names("unseen_l3") + task_names("seen")


def resolve_tasks(spec: str | Sequence[str]) -> list[str]:
    """Task names from splits and task names, comma-separated or as a list ("unseen,unseen_l3",
    "close_jar,seen"), in order and without repeats; the error names the valid splits and tasks."""
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec) if s.strip()]
    if not items:
        raise UnknownTaskError(f"no tasks given; give a split ({', '.join(SPLITS)}) or task names")
    out: list[str] = []
    for item in items:
        if item not in SPLITS and item not in TASKS:
            close = difflib.get_close_matches(item, [*SPLITS, *TASKS], n=1)
            hint = f". Did you mean {close[0]!r}?" if close else ""
            raise UnknownTaskError(
                f"unknown task or split {item!r}; splits: {', '.join(SPLITS)}; "
                f"tasks: {', '.join(TASKS)}{hint}"
            )
        for name in task_names(item) if item in SPLITS else [item]:
            if name not in out:
                out.append(name)
    return out


def get_task_class(name: str) -> type[Task]:
    """The task class of ``name``; the error lists every valid name."""
    try:
        return TASKS[name]
    except KeyError:
        close = difflib.get_close_matches(name, list(TASKS), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise UnknownTaskError(f"unknown task {name!r}.{hint} Valid tasks: {', '.join(TASKS)}") from None


def task_info(name: str) -> TaskInfo:
    """Registry entry of one task (split, level, objects, movable objects, variations)."""
    return get_task_class(name)().info()


def list_tasks(split: str = "all") -> list[TaskInfo]:
    """Registry entries of a split."""
    return [task_info(n) for n in task_names(split)]


__all__ = [
    "SPLITS",
    "TASKS",
    "Task",
    "get_task_class",
    "list_tasks",
    "menu_task_names",
    "resolve_tasks",
    "task_info",
    "task_names",
]
