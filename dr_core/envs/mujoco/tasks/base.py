"""The task interface of the suite: objects, episode initialisation, success, expert.

A task is a small object (as in RLBench and robosuite): it declares its objects, places them
for a seeded episode (``init_episode``), judges success with a pure predicate on the simulator
state plus the task's latched variables (``success``), and writes its expert's waypoints from
the episode's initial state (``expert``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

from dr_core.envs.agnostos import AGNOSTOS_TASKS, agnostos_split
from dr_core.envs.base import Split, TaskInfo
from dr_core.envs.exceptions import EnvError, SceneError
from dr_core.envs.mujoco.expert import Waypoint
from dr_core.envs.mujoco.objects import ObjectSpec

# Where objects may be placed (robot base at the origin, facing +x).
REGION_X = (0.36, 0.62)
REGION_Y = (-0.24, 0.24)


def sample_layout(
    rng: np.random.Generator,
    radii: Sequence[float],
    region_x: tuple[float, float] = REGION_X,
    region_y: tuple[float, float] = REGION_Y,
    fixed: Sequence[tuple[float, float, float]] = (),
    max_tries: int = 2000,
) -> list[np.ndarray]:
    """Positions (x, y) for objects of the given footprint radii, pairwise separated (and apart
    from ``fixed`` (x, y, radius) discs); rejection sampling with a bounded number of tries.

    An early object placed where the later ones cannot fit restarts the whole layout (up to 20
    times); a layout found on the first attempt is what it always was."""
    for attempt in range(20):
        try:
            return _sample_once(rng, radii, region_x, region_y, fixed, max_tries if attempt == 0 else 200)
        except SceneError:
            if attempt == 19:
                raise
    raise AssertionError("unreachable")


def _sample_once(
    rng: np.random.Generator,
    radii: Sequence[float],
    region_x: tuple[float, float],
    region_y: tuple[float, float],
    fixed: Sequence[tuple[float, float, float]],
    max_tries: int,
) -> list[np.ndarray]:
    placed: list[tuple[np.ndarray, float]] = [(np.array(f[:2]), f[2]) for f in fixed]
    out: list[np.ndarray] = []
    for r in radii:
        for _ in range(max_tries):
            p = np.array([rng.uniform(*region_x), rng.uniform(*region_y)])
            if all(np.linalg.norm(p - q) >= r + rq + 0.02 for q, rq in placed):
                placed.append((p, r))
                out.append(p)
                break
        else:
            raise SceneError(
                f"could not place an object of radius {r} m in the region after {max_tries} tries"
            )
    return out


class Task(ABC):
    """One task of the suite. Subclasses set the class attributes and the four methods.

    A task named as an AGNOSTOS task takes its split, level and RLBench name from the
    AGNOSTOS table (:mod:`dr_core.envs.agnostos`); the suite's extra tasks declare them."""

    name: ClassVar[str]
    split: ClassVar[Split]
    level: ClassVar[int | None] = None
    rlbench_name: ClassVar[str | None] = None
    description: ClassVar[str] = ""
    initial_gripper_open: ClassVar[bool] = True
    max_steps: ClassVar[int] = 25

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        name = cls.__dict__.get("name")
        if name not in AGNOSTOS_TASKS:
            return
        split, level = agnostos_split(name)
        declared = {k: cls.__dict__[k] for k in ("split", "level", "rlbench_name") if k in cls.__dict__}
        if declared:
            raise EnvError(
                f"{cls.__name__} ({name!r}) declares {', '.join(declared)}; an AGNOSTOS task takes "
                f"them from dr_core.envs.agnostos (split {split!r}, level {level}, rlbench_name {name!r})"
            )
        cls.split, cls.level, cls.rlbench_name = split, level, name

    @abstractmethod
    def object_specs(self) -> list[ObjectSpec]:
        """Every object of the scene (fixed order: the scene state lists them in it)."""

    @abstractmethod
    def variation_count(self) -> int: ...

    @abstractmethod
    def init_episode(self, sim: Any, rng: np.random.Generator, variation: int) -> list[str]:
        """Place the objects for this episode; return the instruction variants (first = main)."""

    @abstractmethod
    def success(self, sim: Any, variation: int, task_vars: dict[str, Any]) -> bool:
        """Pure predicate on the simulator state (and the task's latched variables)."""

    @abstractmethod
    def expert(self, sim: Any, variation: int) -> list[Waypoint]:
        """The scripted expert's waypoints, from the episode's initial state."""

    def on_reset(self, sim: Any, task_vars: dict[str, Any]) -> None:  # noqa: B027 (optional hook)
        """Set latched variables once the episode's objects have settled."""

    def on_tick(self, sim: Any, task_vars: dict[str, Any]) -> None:  # noqa: B027 (optional hook)
        """Update latched variables after each control tick (e.g. the order of presses)."""

    def info(self) -> TaskInfo:
        specs = self.object_specs()
        return TaskInfo(
            name=self.name,
            split=self.split,
            level=self.level,
            description=self.description,
            objects=tuple(o.name for o in specs),
            movable_objects=tuple(o.name for o in specs if o.graspable),
            variation_count=self.variation_count(),
            rlbench_name=self.rlbench_name,
            max_steps=self.max_steps,
            initial_gripper_open=self.initial_gripper_open,
        )


def resting_on(sim: Any, name: str, half_height: float, surface_z: float, tol: float = 0.012) -> bool:
    """The object's centre is one half-height above ``surface_z`` (within ``tol``) and it is
    not held by the fingers."""
    z = sim.body_pos(name)[2]
    return abs(z - (surface_z + half_height)) <= tol and not sim.touching_fingers(name)


def inside_xy(p: np.ndarray, centre: np.ndarray, half: float) -> bool:
    return bool(abs(p[0] - centre[0]) <= half and abs(p[1] - centre[1]) <= half)
