"""The library store, put together from its parts, and the whole-library loader."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from dr_core.actions import ActionCodec
from dr_core.data.records import Demo
from dr_core.data.store.demos import DemoRecords
from dr_core.data.store.export import LabelExport
from dr_core.data.store.history import LabelHistory
from dr_core.data.store.metadata import LibraryMetadata
from dr_core.data.store.review import ReviewMarks
from dr_core.data.store.scene import SceneEdits
from dr_core.data.store.schema import create_database, open_database
from dr_core.decompose.skills.labels import Vocabulary


class LibraryStore(DemoRecords, LabelHistory, ReviewMarks, SceneEdits, LabelExport):
    """Read and write one library directory. Use :meth:`create` or :meth:`open`.

    Safe to share between threads (one connection behind a lock); several processes may open
    the same library (SQLite WAL), and :class:`LabelConflictError` guards concurrent edits.
    Each job lives in its own part: demos and images (demos.py, images.py), label history
    with undo/redo (history.py), review marks and flags (review.py), object positions at o_0
    (scene.py), export (export.py), on the shared connection and transactions (connection.py)
    over the schema (schema.py).
    """

    @classmethod
    def create(
        cls, path: str | os.PathLike[str], metadata: LibraryMetadata, vocabulary: Vocabulary | None = None
    ) -> LibraryStore:
        """Create a new library in ``path`` (missing or empty directory)."""
        root = Path(path)
        conn, meta = create_database(root, metadata)
        return cls(root, conn, meta, vocabulary)

    @classmethod
    def open(cls, path: str | os.PathLike[str], vocabulary: Vocabulary | None = None) -> LibraryStore:
        """Open an existing library; clear errors for a missing, foreign or corrupt one."""
        root = Path(path)
        conn, metadata = open_database(root)
        return cls(root, conn, metadata, vocabulary)


@dataclass(frozen=True, kw_only=True)
class Library:
    """A loaded library: its metadata and all its demos."""

    root: Path
    metadata: LibraryMetadata
    demos: tuple[Demo, ...]

    def __iter__(self) -> Iterator[Demo]:
        return iter(self.demos)

    def __len__(self) -> int:
        return len(self.demos)

    def by_task(self, task: str) -> list[Demo]:
        return [d for d in self.demos if d.task == task]

    def movable_objects(self, demo: Demo | str) -> tuple[str, ...]:
        """Movable objects of a demo's task (what the skill validation needs)."""
        return self.metadata.movable_objects(demo if isinstance(demo, str) else demo.task)

    @property
    def codec(self) -> ActionCodec:
        return self.metadata.codec()


def shipped_library_path() -> Path:
    """The small default library in the repository's ``assets/library`` (seen tasks of the
    MuJoCo suite, 5 demos each; rebuild it with ``dr build-library --tasks seen
    --episodes-per-task 5 --out assets/library``)."""
    return Path(__file__).resolve().parents[3] / "assets" / "library"


def load_library(path: str | os.PathLike[str]) -> Library:
    """Open the library at ``path`` and read every demo (images stay as file paths)."""
    with LibraryStore.open(path) as store:
        return Library(root=store.root, metadata=store.metadata, demos=tuple(store.demos()))
