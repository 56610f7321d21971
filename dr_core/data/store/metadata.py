"""Per-library metadata: the suite, the action codec, the tasks and how images were taken."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from dr_core.actions import ActionCodec
from dr_core.data.store.errors import LibraryCorruptError
from dr_core.exceptions import LibraryError


@dataclass(frozen=True, kw_only=True)
class TaskMeta:
    """What validation and prompting need to know about a task of the library."""

    name: str
    objects: tuple[str, ...]
    movable_objects: tuple[str, ...]
    split: str = "seen"
    level: int | None = None
    variation_count: int = 1
    description: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "objects": list(self.objects),
            "movable_objects": list(self.movable_objects),
            "split": self.split,
            "level": self.level,
            "variation_count": self.variation_count,
            "description": self.description,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TaskMeta:
        if not isinstance(d, Mapping):
            raise LibraryCorruptError(
                f"a task in the library metadata must be a table with name, objects and "
                f"movable_objects, got {type(d).__name__}"
            )
        return cls(
            name=str(d["name"]),
            objects=tuple(d.get("objects", ())),
            movable_objects=tuple(d.get("movable_objects", ())),
            split=str(d.get("split", "seen")),
            level=d.get("level"),
            variation_count=int(d.get("variation_count", 1)),
            description=str(d.get("description", "")),
        )

    @classmethod
    def from_task_info(cls, info: Any) -> TaskMeta:
        return cls(
            name=info.name,
            objects=tuple(info.objects),
            movable_objects=tuple(info.movable_objects),
            split=info.split,
            level=info.level,
            variation_count=info.variation_count,
            description=info.description,
        )


@dataclass(frozen=True, kw_only=True)
class LibraryMetadata:
    """Per-library facts: the suite, the action codec, the tasks and how images were taken."""

    suite: str
    bounds_min: tuple[float, float, float]
    bounds_max: tuple[float, float, float]
    voxels: int = 100
    rot_step_deg: float = 5.0
    tasks: Mapping[str, TaskMeta] = field(default_factory=dict)
    cameras: tuple[str, ...] = ("front",)
    image_size: tuple[int, int] = (128, 128)
    created_at: float = 0.0
    builder: Mapping[str, Any] = field(default_factory=dict)  # free-form: command, seeds, versions

    def __post_init__(self) -> None:
        object.__setattr__(self, "bounds_min", tuple(float(v) for v in self.bounds_min))
        object.__setattr__(self, "bounds_max", tuple(float(v) for v in self.bounds_max))
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))
        self.codec()  # validates bounds, voxels and rotation step

    @classmethod
    def for_codec(cls, codec: ActionCodec, *, suite: str, **fields: Any) -> LibraryMetadata:
        """The metadata of a new library whose actions ``codec`` encodes."""
        return cls(
            suite=suite,
            bounds_min=tuple(codec.bounds_min.tolist()),
            bounds_max=tuple(codec.bounds_max.tolist()),
            voxels=codec.voxels,
            rot_step_deg=codec.rot_step_deg,
            **fields,
        )

    def codec(self) -> ActionCodec:
        """The action codec every demo of this library was encoded with."""
        return ActionCodec(self.bounds_min, self.bounds_max, self.voxels, self.rot_step_deg)

    def movable_objects(self, task: str) -> tuple[str, ...]:
        """Movable objects of ``task``; the error lists the library's tasks."""
        if task not in self.tasks:
            raise LibraryError(
                f"task {task!r} is not in this library; tasks: {', '.join(self.tasks) or 'none'}"
            )
        return self.tasks[task].movable_objects

    def with_tasks(self, tasks: Mapping[str, TaskMeta]) -> LibraryMetadata:
        merged = dict(self.tasks)
        merged.update(tasks)
        return LibraryMetadata(**{**self.__dict__, "tasks": merged})

    def to_dict(self) -> dict[str, Any]:
        return {
            "suite": self.suite,
            "bounds_min": list(self.bounds_min),
            "bounds_max": list(self.bounds_max),
            "voxels": self.voxels,
            "rot_step_deg": self.rot_step_deg,
            "tasks": {n: t.to_dict() for n, t in self.tasks.items()},
            "cameras": list(self.cameras),
            "image_size": list(self.image_size),
            "created_at": self.created_at,
            "builder": dict(self.builder),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LibraryMetadata:
        if not isinstance(d, Mapping):
            raise LibraryCorruptError(
                "library metadata must be a JSON object with suite, bounds_min, bounds_max "
                f"(and optionally voxels, rot_step_deg, tasks, cameras, image_size), got {type(d).__name__}"
            )
        tasks = d.get("tasks", {})
        if not isinstance(tasks, Mapping):
            raise LibraryCorruptError(
                f"library metadata 'tasks' must map task names to tables, got {type(tasks).__name__}"
            )
        try:
            _check_codec_fields(d)
            return cls(
                suite=str(d["suite"]),
                bounds_min=d["bounds_min"],
                bounds_max=d["bounds_max"],
                voxels=int(d.get("voxels", 100)),
                rot_step_deg=float(d.get("rot_step_deg", 5.0)),
                tasks={n: TaskMeta.from_dict(t) for n, t in d.get("tasks", {}).items()},
                cameras=tuple(d.get("cameras", ("front",))),
                image_size=tuple(d.get("image_size", (128, 128))),
                created_at=float(d.get("created_at", 0.0)),
                builder=dict(d.get("builder", {})),
            )
        except KeyError as e:
            raise LibraryCorruptError(f"library metadata lacks {e.args[0]!r}") from None
        except LibraryError:
            raise
        except (TypeError, ValueError, OverflowError, AttributeError) as e:
            # A hand-edited or damaged record: name the field rules rather than Python's error.
            raise LibraryCorruptError(
                f"library metadata is malformed ({type(e).__name__}: {str(e)[:200]}); valid: suite text, "
                "bounds_min/bounds_max 3 finite numbers each (max > min), voxels a positive integer, "
                "rot_step_deg dividing 360, cameras a list of names, image_size [width, height]"
            ) from None


def _check_codec_fields(d: Mapping[str, Any]) -> None:
    """The codec part of stored metadata, checked with the config's rules (ConfigError -> corrupt)."""
    from dr_core.config import check_codec_values
    from dr_core.exceptions import ConfigError

    try:
        check_codec_values(
            voxels=d.get("voxels", 100),
            rot_step_deg=d.get("rot_step_deg", 5.0),
            bounds_min=d["bounds_min"],
            bounds_max=d["bounds_max"],
        )
    except ConfigError as e:
        raise LibraryCorruptError(f"library metadata: {e}") from None
