"""The library store: one directory holding an SQLite database and the keyframe images.

Layout::

    <library>/library.db        SQLite (WAL mode): metadata, demos, keyframes, labels,
                                label history, flags
    <library>/images/<demo>/     PNG files, one per keyframe and camera

Every write is one transaction (a demo with its keyframes and images lands whole or not at
all). Each demo carries a ``version`` that every label or flag change bumps; writers pass the
version they read (``expected_version``) and a stale one is refused with
:class:`LabelConflictError` (optimistic concurrency for the dashboard). Label history records
who or what set each label, when, and the previous value, and can be undone.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import re
import shutil
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.actions import ActionCodec
from dr_core.data.records import Demo, Keyframe
from dr_core.exceptions import LibraryError
from dr_core.skills.labels import SkillLabel, Vocabulary, default_vocabulary

log = logging.getLogger("dr.store")

SCHEMA_VERSION = 1
FORMAT_NAME = "dr-library"
DB_NAME = "library.db"
IMAGES_DIR = "images"
_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")


class LibraryNotFoundError(LibraryError, FileNotFoundError):
    """No library at the path."""


class NotALibraryError(LibraryError):
    """The directory (or its database) is not a D&R library."""


class LibraryCorruptError(LibraryError):
    """The library database cannot be read."""


class LibraryVersionError(LibraryError):
    """The library was written with another schema version."""


class LibraryReadOnlyError(LibraryError):
    """The library folder or database cannot be written (read-only folder or file system)."""


class LibraryDiskFullError(LibraryError):
    """The disk holding the library is full; nothing of the failed write was kept."""


class LibraryReplacedError(LibraryError):
    """The database file or its WAL file was deleted or replaced under an open store.

    Writing on would go into a deleted file and be lost, so the store refuses every further
    write; reopen the library (restart the dashboard) to go on.
    """


# SQLite primary result codes (sqlite3.Error.sqlite_errorcode & 0xFF) that are about the
# folder or the disk, not about the database's contents.
_SQLITE_PERM, _SQLITE_READONLY, _SQLITE_IOERR, _SQLITE_FULL, _SQLITE_CANTOPEN = 3, 8, 10, 13, 14


def _folder_error(e: BaseException, root: Path) -> LibraryError | None:
    """The clear error for a full disk or a read-only folder behind ``e``, else None."""
    code = getattr(e, "sqlite_errorcode", None)
    primary = code & 0xFF if isinstance(code, int) else None
    err = getattr(e, "errno", None)
    if primary == _SQLITE_FULL or err in (errno.ENOSPC, errno.EDQUOT):
        return LibraryDiskFullError(
            f"the disk holding the library at {root} is full ({e}); the change was not saved. "
            "Free some space and try again"
        )
    writable = os.access(root, os.W_OK) and (
        not (root / DB_NAME).exists() or os.access(root / DB_NAME, os.W_OK)
    )
    if (
        primary in (_SQLITE_READONLY, _SQLITE_PERM)
        or err in (errno.EROFS, errno.EACCES, errno.EPERM)
        or (primary in (_SQLITE_CANTOPEN, _SQLITE_IOERR) and not writable)
    ):
        return LibraryReadOnlyError(
            f"the library at {root} cannot be written ({e}): the folder or {DB_NAME} is read-only "
            f"(SQLite also needs to create {DB_NAME}-wal and {DB_NAME}-shm next to it). Make the "
            "folder and its files writable, or copy the library to a writable folder"
        )
    return None


def _file_id(path: Path) -> tuple[int, int] | None:
    """(device, inode) of ``path``, or None when it is missing."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return (st.st_dev, st.st_ino)


class DemoNotFoundError(LibraryError, KeyError):
    """No demo with that id in the library."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class LabelConflictError(LibraryError):
    """A write was based on a stale version of the demo (someone else changed it)."""

    def __init__(self, demo_id: str, expected: int, actual: int):
        self.demo_id, self.expected, self.actual = demo_id, expected, actual
        super().__init__(
            f"demo {demo_id!r} was changed by someone else: you edited version {expected}, it is "
            f"now at version {actual}; reload the demo and apply your change again"
        )


# -- metadata ---------------------------------------------------------------------------------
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


# -- query results ----------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class DemoSummary:
    """One row of :meth:`LibraryStore.list_demos`."""

    id: str
    task: str
    variation: int
    instruction: str
    num_segments: int
    num_labelled: int
    flagged: bool
    flag_note: str
    version: int
    seed: int | None
    split: str | None

    @property
    def fully_labelled(self) -> bool:
        return self.num_labelled == self.num_segments


@dataclass(frozen=True, kw_only=True)
class LabelHistoryEntry:
    """One label change: segment ``segment`` (0-based) of ``demo_id`` went from ``old`` to ``new``."""

    id: int
    demo_id: str
    segment: int
    old: str | None
    new: str | None
    source: str
    changed_at: float
    note: str
    kind: str  # "set" or "undo"
    undone: bool

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE demos (
    id TEXT PRIMARY KEY,
    task TEXT NOT NULL,
    variation INTEGER NOT NULL,
    instruction TEXT NOT NULL,
    num_segments INTEGER NOT NULL,
    seed INTEGER,
    initial_state TEXT,
    extra TEXT NOT NULL DEFAULT '{}',
    flagged INTEGER NOT NULL DEFAULT 0,
    flag_note TEXT NOT NULL DEFAULT '',
    version INTEGER NOT NULL DEFAULT 1,
    created_at REAL NOT NULL
);
CREATE INDEX demos_task ON demos(task);
CREATE TABLE keyframes (
    demo_id TEXT NOT NULL REFERENCES demos(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,
    frame INTEGER NOT NULL,
    data TEXT NOT NULL,
    label TEXT,
    label_source TEXT,
    label_at REAL,
    PRIMARY KEY (demo_id, idx)
);
CREATE TABLE images (
    demo_id TEXT NOT NULL REFERENCES demos(id) ON DELETE CASCADE,
    idx INTEGER NOT NULL,
    camera TEXT NOT NULL,
    path TEXT NOT NULL,
    PRIMARY KEY (demo_id, idx, camera)
);
CREATE TABLE label_history (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    demo_id TEXT NOT NULL REFERENCES demos(id) ON DELETE CASCADE,
    segment INTEGER NOT NULL,
    old_label TEXT,
    new_label TEXT,
    source TEXT NOT NULL,
    changed_at REAL NOT NULL,
    note TEXT NOT NULL DEFAULT '',
    kind TEXT NOT NULL DEFAULT 'set',
    undone INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX history_demo ON label_history(demo_id, id);
"""


def _check_id(demo_id: str) -> None:
    if not isinstance(demo_id, str) or not _ID_RE.match(demo_id):
        raise LibraryError(
            f"demo id {demo_id!r} must be 1-128 characters of letters, digits, '_', '-' or '.' "
            "(it names the demo's image folder)"
        )


IMAGE_FORMATS = ("png", "webp", "jpeg")  # png lossless; webp/jpeg lossy, a tenth of the size


def _save_png(image: np.ndarray, path: Path, image_format: str = "png") -> None:
    from PIL import Image  # pillow is in the sim extra; only writing images needs it

    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] not in (3, 4):
        raise LibraryError(f"images must be H x W x 3 uint8 arrays, got {arr.dtype} {arr.shape}")
    if image_format == "png":
        Image.fromarray(arr).save(path, format="PNG", optimize=True)
    elif image_format == "webp":
        Image.fromarray(arr).save(path, format="WEBP", quality=75, method=4)
    elif image_format == "jpeg":
        Image.fromarray(arr[..., :3]).save(path, format="JPEG", quality=85)
    else:
        raise LibraryError(f"unknown image format {image_format!r}; valid: {', '.join(IMAGE_FORMATS)}")


class LibraryStore:
    """Read and write one library directory. Use :meth:`create` or :meth:`open`.

    Safe to share between threads (one connection behind a lock); several processes may open
    the same library (SQLite WAL), and :class:`LabelConflictError` guards concurrent edits.
    """

    def __init__(
        self, root: Path, conn: sqlite3.Connection, metadata: LibraryMetadata, vocabulary: Vocabulary | None
    ):
        self.root = root
        self._conn = conn
        self._lock = threading.RLock()
        self._metadata = metadata
        self.vocabulary = vocabulary or default_vocabulary()
        # The database and WAL files this connection uses; a change means they were deleted or
        # replaced under us (see _check_files).
        self._db_id = _file_id(root / DB_NAME)
        self._wal_id = _file_id(root / f"{DB_NAME}-wal")
        self._replaced: str | None = None

    # -- opening ----------------------------------------------------------------------------
    @staticmethod
    def _connect(db: Path) -> sqlite3.Connection:
        conn = sqlite3.connect(str(db), check_same_thread=False, timeout=10.0, isolation_level=None)
        conn.row_factory = sqlite3.Row
        conn.execute("PRAGMA foreign_keys = ON")
        return conn

    @classmethod
    def create(
        cls, path: str | os.PathLike[str], metadata: LibraryMetadata, vocabulary: Vocabulary | None = None
    ) -> LibraryStore:
        """Create a new library in ``path`` (missing or empty directory)."""
        root = Path(path)
        if root.exists() and not root.is_dir():
            raise NotALibraryError(f"{root} exists and is not a directory")
        if root.is_dir() and any(root.iterdir()):
            if (root / DB_NAME).exists():
                raise LibraryError(f"{root} already holds a library; open it with LibraryStore.open")
            raise NotALibraryError(
                f"{root} is not empty and holds no library; choose an empty or new directory"
            )
        try:
            root.mkdir(parents=True, exist_ok=True)
            (root / IMAGES_DIR).mkdir(exist_ok=True)
            conn = cls._connect(root / DB_NAME)
        except (OSError, sqlite3.Error) as e:
            raise (
                _folder_error(e, root) or LibraryError(f"cannot create a library in {root}: {e}")
            ) from None
        try:
            conn.execute("PRAGMA journal_mode = WAL")
            conn.executescript("BEGIN;" + _SCHEMA + "COMMIT;")
            meta = (
                metadata
                if metadata.created_at
                else LibraryMetadata(**{**metadata.__dict__, "created_at": time.time()})
            )
            rows = [
                ("format", FORMAT_NAME),
                ("schema_version", str(SCHEMA_VERSION)),
                ("metadata", json.dumps(meta.to_dict())),
            ]
            conn.execute("BEGIN")
            conn.executemany("INSERT INTO meta(key, value) VALUES (?, ?)", rows)
            conn.execute("COMMIT")
        except sqlite3.Error as e:
            conn.close()
            raise (
                _folder_error(e, root) or LibraryError(f"cannot create a library in {root}: {e}")
            ) from None
        except Exception:
            conn.close()
            raise
        return cls(root, conn, meta, vocabulary)

    @classmethod
    def open(cls, path: str | os.PathLike[str], vocabulary: Vocabulary | None = None) -> LibraryStore:
        """Open an existing library; clear errors for a missing, foreign or corrupt one."""
        root = Path(path)
        if not root.exists():
            raise LibraryNotFoundError(
                f"no library at {root}; build one with: dr build-library --tasks seen "
                f"--episodes-per-task 5 --out {root}"
            )
        if not root.is_dir():
            raise NotALibraryError(f"{root} is a file, not a library directory")
        db = root / DB_NAME
        if not db.is_file():
            entries = sorted(p.name for p in root.iterdir())[:8]
            what = f"it contains {', '.join(entries)}" if entries else "it is empty"
            raise NotALibraryError(f"{root} is not a D&R library (no {DB_NAME}); {what}")
        try:
            conn = cls._connect(db)
            conn.execute("PRAGMA journal_mode = WAL")
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as e:
            clear = _folder_error(e, root)
            if clear is not None:
                raise clear from None
            raise LibraryCorruptError(
                f"{db} is not a readable SQLite database ({e}); rebuild the library"
            ) from None
        try:
            if "meta" not in tables:
                raise NotALibraryError(f"{db} is an SQLite database but not a D&R library (no meta table)")
            meta = {r["key"]: r["value"] for r in conn.execute("SELECT key, value FROM meta")}
            if meta.get("format") != FORMAT_NAME:
                raise NotALibraryError(f"{db} is not a D&R library (format {meta.get('format')!r})")
            try:
                version = int(meta.get("schema_version", "0"))
            except (TypeError, ValueError):
                raise LibraryCorruptError(
                    f"{db} has schema_version {str(meta.get('schema_version'))[:40]!r}; it must be an "
                    f"integer (this dr_core reads version {SCHEMA_VERSION})"
                ) from None
            if version != SCHEMA_VERSION:
                newer = "a newer" if version > SCHEMA_VERSION else "an older"
                raise LibraryVersionError(
                    f"{root} has schema version {version}, written by {newer} dr_core; this one reads "
                    f"version {SCHEMA_VERSION}"
                )
            missing = {"demos", "keyframes", "images", "label_history"} - tables
            if missing:
                raise LibraryCorruptError(f"{db} lacks tables {sorted(missing)}; rebuild the library")
            try:
                metadata = LibraryMetadata.from_dict(json.loads(meta["metadata"]))
            except (KeyError, ValueError, TypeError) as e:
                raise LibraryCorruptError(f"{db} has unreadable metadata ({str(e)[:200]})") from None
        except LibraryError:
            conn.close()
            raise
        except sqlite3.DatabaseError as e:
            conn.close()
            clear = _folder_error(e, root)
            if clear is not None:
                raise clear from None
            raise LibraryCorruptError(f"{db} is damaged ({e}); rebuild the library") from None
        return cls(root, conn, metadata, vocabulary)

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    def __enter__(self) -> LibraryStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- metadata ---------------------------------------------------------------------------
    @property
    def metadata(self) -> LibraryMetadata:
        return self._metadata

    def update_metadata(self, metadata: LibraryMetadata) -> None:
        """Replace the stored metadata (e.g. tasks added by a resumed build)."""
        with self._lock, self._tx() as c:
            c.execute("UPDATE meta SET value = ? WHERE key = 'metadata'", (json.dumps(metadata.to_dict()),))
        self._metadata = metadata

    # -- transactions -----------------------------------------------------------------------
    class _Tx:
        def __init__(self, store: LibraryStore):
            self.store = store
            self.conn = store._conn

        def __enter__(self) -> sqlite3.Connection:
            self.store._check_files("before")
            try:
                self.conn.execute("BEGIN IMMEDIATE")
            except sqlite3.Error as e:
                self.store._raise_clear(e)
            try:
                # Again under the write lock: a file swapped while we waited for it counts too.
                self.store._check_files("before")
            except LibraryReplacedError:
                self.conn.execute("ROLLBACK")
                raise
            return self.conn

        def __exit__(self, exc_type, exc, tb) -> None:
            if exc_type is not None:
                try:
                    self.conn.execute("ROLLBACK")
                except sqlite3.Error:
                    pass  # SQLite already rolled back (e.g. after SQLITE_FULL)
                if isinstance(exc, sqlite3.Error):
                    self.store._raise_clear(exc)
                return
            try:
                self.conn.execute("COMMIT")
            except sqlite3.Error as e:
                try:
                    self.conn.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
                self.store._raise_clear(e)
            self.store._check_files("after")

    def _tx(self) -> LibraryStore._Tx:
        return LibraryStore._Tx(self)

    def _raise_clear(self, e: sqlite3.Error) -> None:
        """Re-raise a failed write's SQLite error as the library error a user can act on."""
        clear = _folder_error(e, self.root)
        if clear is not None:
            raise clear from None
        raise LibraryError(f"writing the library at {self.root} failed: {e}") from None

    def _check_files(self, when: str) -> None:
        """Refuse to write once library.db or its WAL file is not the one this connection uses.

        While a connection is open SQLite never deletes the WAL file, so a missing or new one
        means another process believed no one had the library open (its locks were dropped,
        e.g. by a plain open() + close() of library.db in this process) and removed it: every
        write from here would go into a deleted file and be lost.
        """
        if self._replaced is None:
            db_id = _file_id(self.root / DB_NAME)
            wal_id = _file_id(self.root / f"{DB_NAME}-wal")
            if self._wal_id is None and db_id == self._db_id:
                self._wal_id = wal_id  # the WAL file appears with the first write
            elif db_id != self._db_id:
                self._replaced = f"{DB_NAME} was {'deleted' if db_id is None else 'replaced'}"
            elif wal_id != self._wal_id:
                self._replaced = f"{DB_NAME}-wal was {'deleted' if wal_id is None else 'replaced'}"
            if self._replaced is not None:
                log.error("library %s: %s under an open store; writes refused", self.root, self._replaced)
        if self._replaced is not None:
            lost = " The change just committed may not have reached the disk." if when == "after" else ""
            raise LibraryReplacedError(
                f"the library at {self.root} changed under this program: {self._replaced} by another "
                f"process while it was open here, so writes are refused (they would be lost).{lost} "
                "Reopen the library (restart the dashboard) and check your last changes"
            )

    # -- demos ------------------------------------------------------------------------------
    def add_demo(
        self,
        demo: Demo,
        *,
        seed: int | None = None,
        initial_state: Mapping[str, Any] | None = None,
        extra: Mapping[str, Any] | None = None,
        overwrite: bool = False,
        image_format: str = "png",
    ) -> None:
        """Store a demo with its keyframes, labels and in-memory images (written as
        ``image_format``: png, webp or jpeg), all or nothing."""
        _check_id(demo.id)
        if image_format not in IMAGE_FORMATS:
            raise LibraryError(f"unknown image format {image_format!r}; valid: {', '.join(IMAGE_FORMATS)}")
        with self._lock:
            exists = self.has_demo(demo.id)
            if exists and not overwrite:
                raise LibraryError(
                    f"demo {demo.id!r} is already in the library; pass overwrite=True to replace it"
                )
            images_root = self.root / IMAGES_DIR
            tmp = images_root / f".tmp-{uuid.uuid4().hex}"
            try:
                tmp.mkdir(parents=True)
            except OSError as e:
                raise (
                    _folder_error(e, self.root) or LibraryError(f"cannot write to {images_root}: {e}")
                ) from None
            rows_img: list[tuple[str, int, str, str]] = []
            try:
                for idx, kf in enumerate(demo.keyframes):
                    for cam, img in kf.images.items():
                        if isinstance(img, Path):
                            rel = os.path.relpath(img, self.root) if img.is_absolute() else str(img)
                            rows_img.append((demo.id, idx, cam, rel))
                            continue
                        name = f"kf{idx:03d}_{cam}.{'jpg' if image_format == 'jpeg' else image_format}"
                        try:
                            _save_png(img, tmp / name, image_format)
                        except OSError as e:
                            clear = _folder_error(e, self.root)
                            raise (clear or LibraryError(f"cannot write image {tmp / name}: {e}")) from None
                        rows_img.append((demo.id, idx, cam, f"{IMAGES_DIR}/{demo.id}/{name}"))
                now = time.time()
                with self._tx() as c:
                    if exists:
                        c.execute("DELETE FROM demos WHERE id = ?", (demo.id,))
                    c.execute(
                        "INSERT INTO demos(id, task, variation, instruction, num_segments, seed, "
                        "initial_state, extra, created_at)"
                        " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (
                            demo.id,
                            demo.task,
                            demo.variation,
                            demo.instruction,
                            demo.num_segments,
                            seed,
                            json.dumps(initial_state) if initial_state is not None else None,
                            json.dumps(dict(extra or {})),
                            now,
                        ),
                    )
                    for idx, kf in enumerate(demo.keyframes):
                        d = kf.to_dict()
                        d.pop("images", None)
                        d.pop("label", None)
                        lab = kf.label
                        c.execute(
                            "INSERT INTO keyframes(demo_id, idx, frame, data, label, label_source, "
                            "label_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                            (
                                demo.id,
                                idx,
                                kf.frame,
                                json.dumps(d),
                                str(lab) if lab else None,
                                lab.source if lab else None,
                                lab.labeled_at if lab else None,
                            ),
                        )
                        if lab is not None and idx > 0:
                            c.execute(
                                "INSERT INTO label_history(demo_id, segment, old_label, new_label, "
                                "source, changed_at, note)"
                                " VALUES (?, ?, NULL, ?, ?, ?, 'stored with the demo')",
                                (demo.id, idx - 1, str(lab), lab.source, lab.labeled_at or now),
                            )
                    c.executemany(
                        "INSERT INTO images(demo_id, idx, camera, path) VALUES (?, ?, ?, ?)", rows_img
                    )
                    final = images_root / demo.id
                    if final.exists():
                        shutil.rmtree(final)
                    if any(tmp.iterdir()):
                        os.replace(tmp, final)  # inside the transaction: a failed rename rolls back
            finally:
                if tmp.exists():
                    shutil.rmtree(tmp, ignore_errors=True)

    def has_demo(self, demo_id: str) -> bool:
        with self._lock:
            return self._conn.execute("SELECT 1 FROM demos WHERE id = ?", (demo_id,)).fetchone() is not None

    def demo_ids(self, task: str | None = None) -> list[str]:
        with self._lock:
            if task is None:
                return [r[0] for r in self._conn.execute("SELECT id FROM demos ORDER BY task, id")]
            return [
                r[0] for r in self._conn.execute("SELECT id FROM demos WHERE task = ? ORDER BY id", (task,))
            ]

    def __len__(self) -> int:
        with self._lock:
            return int(self._conn.execute("SELECT COUNT(*) FROM demos").fetchone()[0])

    def _row(self, demo_id: str) -> sqlite3.Row:
        row = self._conn.execute("SELECT * FROM demos WHERE id = ?", (demo_id,)).fetchone()
        if row is None:
            n = len(self)
            raise DemoNotFoundError(
                f"no demo {demo_id!r} in the library at {self.root} ({n} demos; list them with list_demos())"
            )
        return row

    def get_demo(self, demo_id: str) -> Demo:
        """The demo, its labels, and its images as absolute file paths."""
        with self._lock:
            row = self._row(demo_id)
            kfs = self._conn.execute(
                "SELECT * FROM keyframes WHERE demo_id = ? ORDER BY idx", (demo_id,)
            ).fetchall()
            imgs = self._conn.execute(
                "SELECT idx, camera, path FROM images WHERE demo_id = ?", (demo_id,)
            ).fetchall()
        by_idx: dict[int, dict[str, str]] = {}
        for r in imgs:
            if self._image_inside(r["path"]) is not None:
                by_idx.setdefault(r["idx"], {})[r["camera"]] = r["path"]
        keyframes = []
        for r in kfs:
            try:
                d = json.loads(r["data"])
                if not isinstance(d, dict):
                    raise TypeError(f"the row holds a JSON {type(d).__name__}, not an object")
                d["images"] = by_idx.get(r["idx"], {})
                d["label"] = (
                    {
                        "text": r["label"],
                        "source": r["label_source"] or "unknown",
                        "labeled_at": r["label_at"],
                    }
                    if r["label"]
                    else None
                )
                keyframes.append(Keyframe.from_dict(d, image_root=self.root))
            except (KeyError, TypeError, ValueError, AttributeError, RecursionError) as e:
                raise LibraryCorruptError(
                    f"demo {demo_id!r}, keyframe {r['idx']} in {self.root / DB_NAME} is damaged "
                    f"({type(e).__name__}: {str(e)[:200]}); a keyframe needs frame, gripper_pose "
                    "{position, quat_wxyz} and gripper_open. Delete the demo "
                    "(LibraryStore.delete_demo) or rebuild the library"
                ) from None
        try:
            return Demo(
                id=row["id"],
                task=row["task"],
                variation=row["variation"],
                instruction=row["instruction"],
                keyframes=tuple(keyframes),
            )
        except LibraryError as e:
            raise LibraryCorruptError(f"demo {demo_id!r} in {self.root / DB_NAME} is damaged: {e}") from None

    def demos(self, task: str | None = None) -> Iterator[Demo]:
        for demo_id in self.demo_ids(task):
            yield self.get_demo(demo_id)

    def demo_version(self, demo_id: str) -> int:
        with self._lock:
            return int(self._row(demo_id)["version"])

    def demo_seed(self, demo_id: str) -> int | None:
        with self._lock:
            return self._row(demo_id)["seed"]

    def initial_state(self, demo_id: str) -> dict[str, Any] | None:
        """The env state the demo started from (``env.reset(state=...)`` replays it)."""
        with self._lock:
            raw = self._row(demo_id)["initial_state"]
        return json.loads(raw) if raw else None

    def delete_demo(self, demo_id: str) -> None:
        with self._lock:
            self._row(demo_id)
            with self._tx() as c:
                c.execute("DELETE FROM demos WHERE id = ?", (demo_id,))
            shutil.rmtree(self.root / IMAGES_DIR / demo_id, ignore_errors=True)

    def list_demos(
        self,
        *,
        task: str | None = None,
        split: str | None = None,
        flagged: bool | None = None,
        labelled: bool | None = None,
        search: str | None = None,
        limit: int | None = None,
        offset: int = 0,
    ) -> list[DemoSummary]:
        """Demo summaries, filtered: by task, split (from metadata), flag, whether every segment
        is labelled, and a case-insensitive substring of the id or instruction."""
        where, args = [], []
        if task is not None:
            where.append("d.task = ?")
            args.append(task)
        if split is not None:
            tasks = [n for n, t in self._metadata.tasks.items() if t.split == split]
            where.append(f"d.task IN ({','.join('?' * len(tasks))})" if tasks else "0")
            args.extend(tasks)
        if flagged is not None:
            where.append("d.flagged = ?")
            args.append(int(flagged))
        if search:
            where.append("(LOWER(d.id) LIKE ? OR LOWER(d.instruction) LIKE ?)")
            args.extend([f"%{search.lower()}%"] * 2)
        sql = (
            "SELECT d.*, (SELECT COUNT(*) FROM keyframes k WHERE k.demo_id = d.id AND k.idx > 0 AND "
            "k.label IS NOT NULL)"
            " AS labelled FROM demos d"
            + (" WHERE " + " AND ".join(where) if where else "")
            + " ORDER BY d.task, d.id"
        )
        with self._lock:
            rows = self._conn.execute(sql, args).fetchall()
        out = []
        for r in rows:
            s = DemoSummary(
                id=r["id"],
                task=r["task"],
                variation=r["variation"],
                instruction=r["instruction"],
                num_segments=r["num_segments"],
                num_labelled=r["labelled"],
                flagged=bool(r["flagged"]),
                flag_note=r["flag_note"],
                version=r["version"],
                seed=r["seed"],
                split=self._metadata.tasks[r["task"]].split if r["task"] in self._metadata.tasks else None,
            )
            if labelled is None or s.fully_labelled == labelled:
                out.append(s)
        return out[offset : None if limit is None else offset + limit]

    # -- labels -----------------------------------------------------------------------------
    def _check_version(self, c: sqlite3.Connection, demo_id: str, expected: int | None) -> int:
        row = c.execute("SELECT version FROM demos WHERE id = ?", (demo_id,)).fetchone()
        if row is None:
            raise DemoNotFoundError(f"no demo {demo_id!r} in the library at {self.root}")
        if expected is not None and int(expected) != row[0]:
            raise LabelConflictError(demo_id, int(expected), row[0])
        return int(row[0])

    def _parse(self, label: SkillLabel | str | None) -> SkillLabel | None:
        if label is None or (isinstance(label, str) and not label.strip()):
            return None
        return label if isinstance(label, SkillLabel) else SkillLabel.parse(label, self.vocabulary)

    def set_labels(
        self,
        demo_id: str,
        labels: Mapping[int, SkillLabel | str | None] | Sequence[SkillLabel | str | None],
        *,
        source: str,
        expected_version: int | None = None,
        note: str = "",
    ) -> int:
        """Set labels of segments (0-based; a sequence sets all of them), in one transaction.

        ``None`` clears a label. Returns the demo's new version. Raises
        :class:`LabelConflictError` if ``expected_version`` is stale and
        :class:`~dr_core.exceptions.SkillLabelError` for a label that does not parse.
        """
        if not source:
            raise LibraryError("a label change needs a source (an annotator name or 'human')")
        items = dict(enumerate(labels)) if not isinstance(labels, Mapping) else dict(labels)
        parsed = {int(k): self._parse(v) for k, v in items.items()}  # parse before touching the db
        now = time.time()
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version)
            n = c.execute("SELECT num_segments FROM demos WHERE id = ?", (demo_id,)).fetchone()[0]
            if isinstance(labels, Sequence) and not isinstance(labels, Mapping) and len(items) != n:
                raise LibraryError(f"demo {demo_id!r} has {n} segments, got {len(items)} labels")
            changed = False
            for seg, lab in sorted(parsed.items()):
                if not 0 <= seg < n:
                    raise LibraryError(f"demo {demo_id!r} has segments 0..{n - 1}, got segment {seg}")
                old = c.execute(
                    "SELECT label FROM keyframes WHERE demo_id = ? AND idx = ?", (demo_id, seg + 1)
                ).fetchone()[0]
                new = str(lab) if lab else None
                if old == new:
                    continue
                changed = True
                self._write_label(c, demo_id, seg, new, source, now)
                self._record(c, demo_id, seg, old, new, source, now, note, "set")
            if changed:
                version += 1
                c.execute("UPDATE demos SET version = ? WHERE id = ?", (version, demo_id))
        return version

    def set_label(
        self,
        demo_id: str,
        segment: int,
        label: SkillLabel | str | None,
        *,
        source: str,
        expected_version: int | None = None,
        note: str = "",
    ) -> int:
        """Set one segment's label (0-based segment index); see :meth:`set_labels`."""
        return self.set_labels(
            demo_id, {segment: label}, source=source, expected_version=expected_version, note=note
        )

    def label_history(
        self, demo_id: str | None = None, segment: int | None = None, limit: int | None = None
    ) -> list[LabelHistoryEntry]:
        """Label changes, newest first."""
        where, args = [], []
        if demo_id is not None:
            where.append("demo_id = ?")
            args.append(demo_id)
        if segment is not None:
            where.append("segment = ?")
            args.append(segment)
        sql = (
            "SELECT * FROM label_history"
            + (" WHERE " + " AND ".join(where) if where else "")
            + " ORDER BY id DESC"
        )
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        with self._lock:
            rows = self._conn.execute(sql, args).fetchall()
        return [
            LabelHistoryEntry(
                id=r["id"],
                demo_id=r["demo_id"],
                segment=r["segment"],
                old=r["old_label"],
                new=r["new_label"],
                source=r["source"],
                changed_at=r["changed_at"],
                note=r["note"],
                kind=r["kind"],
                undone=bool(r["undone"]),
            )
            for r in rows
        ]

    @staticmethod
    def _write_label(
        c: sqlite3.Connection, demo_id: str, segment: int, label: str | None, source: str | None, now: float
    ) -> None:
        """Set one segment's stored label (0-based segment; ``None`` clears it)."""
        c.execute(
            "UPDATE keyframes SET label = ?, label_source = ?, label_at = ? WHERE demo_id = ? AND idx = ?",
            (label, source if label else None, now if label else None, demo_id, segment + 1),
        )

    @staticmethod
    def _record(
        c: sqlite3.Connection,
        demo_id: str,
        segment: int,
        old: str | None,
        new: str | None,
        source: str,
        now: float,
        note: str,
        kind: str,
    ) -> None:
        """Append one row to the label history."""
        c.execute(
            "INSERT INTO label_history"
            "(demo_id, segment, old_label, new_label, source, changed_at, note, kind)"
            " VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (demo_id, segment, old, new, source, now, note, kind),
        )

    @staticmethod
    def _entry(row: sqlite3.Row, demo_id: str, undone: bool) -> LabelHistoryEntry:
        return LabelHistoryEntry(
            id=row["id"],
            demo_id=demo_id,
            segment=row["segment"],
            old=row["old_label"],
            new=row["new_label"],
            source=row["source"],
            changed_at=row["changed_at"],
            note=row["note"],
            kind="set",
            undone=undone,
        )

    def undo_last(
        self, demo_id: str, *, source: str = "human", expected_version: int | None = None
    ) -> LabelHistoryEntry | None:
        """Revert the newest label change of ``demo_id`` not yet undone; returns it (None if
        there is nothing to undo). The revert itself is recorded as an ``undo`` entry."""
        now = time.time()
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version)
            row = c.execute(
                "SELECT * FROM label_history WHERE demo_id = ? AND kind = 'set' AND undone = 0 AND "
                "note != 'stored with the demo'"
                " ORDER BY id DESC LIMIT 1",
                (demo_id,),
            ).fetchone()
            if row is None:
                return None
            prev_source = c.execute(
                "SELECT source FROM label_history WHERE demo_id = ? AND segment = ? AND id < ? AND "
                "new_label IS ? ORDER BY id DESC LIMIT 1",
                (demo_id, row["segment"], row["id"], row["old_label"]),
            ).fetchone()
            self._write_label(
                c, demo_id, row["segment"], row["old_label"], prev_source[0] if prev_source else source, now
            )
            c.execute("UPDATE label_history SET undone = 1 WHERE id = ?", (row["id"],))
            self._record(
                c,
                demo_id,
                row["segment"],
                row["new_label"],
                row["old_label"],
                source,
                now,
                f"undo of change {row['id']}",
                "undo",
            )
            c.execute("UPDATE demos SET version = ? WHERE id = ?", (version + 1, demo_id))
        return self._entry(row, demo_id, undone=True)

    def redo_last(
        self, demo_id: str, *, source: str = "human", expected_version: int | None = None
    ) -> LabelHistoryEntry | None:
        """Re-apply the change undone most recently; returns it (None if there is nothing to
        redo, including after a new edit, which clears the redo stack). Recorded as ``redo``."""
        now = time.time()
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version)
            # The newest undo not consumed by an earlier redo...
            undo_row = c.execute(
                "SELECT * FROM label_history WHERE demo_id = ? AND kind = 'undo' AND undone = 0"
                " ORDER BY id DESC LIMIT 1",
                (demo_id,),
            ).fetchone()
            if undo_row is None:
                return None
            # ... and no new edit since it.
            newer = c.execute(
                "SELECT 1 FROM label_history WHERE demo_id = ? AND kind = 'set' AND id > ? LIMIT 1",
                (demo_id, undo_row["id"]),
            ).fetchone()
            m = re.match(r"undo of change (\d+)$", undo_row["note"] or "")
            if newer is not None or m is None:
                return None
            row = c.execute("SELECT * FROM label_history WHERE id = ?", (int(m.group(1)),)).fetchone()
            self._write_label(c, demo_id, row["segment"], row["new_label"], row["source"], now)
            c.execute("UPDATE label_history SET undone = 0 WHERE id = ?", (row["id"],))
            c.execute("UPDATE label_history SET undone = 1 WHERE id = ?", (undo_row["id"],))
            self._record(
                c,
                demo_id,
                row["segment"],
                row["old_label"],
                row["new_label"],
                source,
                now,
                f"redo of change {row['id']}",
                "redo",
            )
            c.execute("UPDATE demos SET version = ? WHERE id = ?", (version + 1, demo_id))
        return self._entry(row, demo_id, undone=False)

    def mark_reviewed(
        self, demo_id: str, *, source: str = "human", expected_version: int | None = None
    ) -> int:
        """Record that a person checked every label of the demo as it is; returns the new version."""
        now = time.time()
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version) + 1
            self._record(c, demo_id, -1, None, None, source, now, "labels reviewed", "review")
            c.execute("UPDATE demos SET version = ? WHERE id = ?", (version, demo_id))
        return version

    def reviewed_ids(self) -> set[str]:
        """Demos whose latest history entry is a review (no label change since)."""
        with self._lock:
            rows = self._conn.execute(
                "SELECT demo_id, kind FROM label_history h WHERE id = (SELECT MAX(id) FROM label_history"
                " WHERE demo_id = h.demo_id)"
            ).fetchall()
        return {r["demo_id"] for r in rows if r["kind"] == "review"}

    # -- flags ------------------------------------------------------------------------------
    def set_flag(
        self, demo_id: str, flagged: bool, note: str = "", *, expected_version: int | None = None
    ) -> int:
        """Flag a demo for review (or clear the flag); returns the new version."""
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version) + 1
            c.execute(
                "UPDATE demos SET flagged = ?, flag_note = ?, version = ? WHERE id = ?",
                (int(bool(flagged)), note if flagged else "", version, demo_id),
            )
        return version

    # -- export -----------------------------------------------------------------------------
    def export_labels(self, path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
        """All labels as JSON-ready data ``{"demos": {id: {task, instruction, labels: [...]}}}``,
        written to ``path`` when given."""
        with self._lock:
            rows = self._conn.execute(
                "SELECT d.id, d.task, d.instruction, d.version, d.flagged, k.idx, k.label, "
                "k.label_source, k.label_at"
                " FROM demos d JOIN keyframes k ON k.demo_id = d.id WHERE k.idx > 0 ORDER BY "
                "d.task, d.id, k.idx"
            ).fetchall()
        demos: dict[str, Any] = {}
        for r in rows:
            d = demos.setdefault(
                r["id"],
                {
                    "task": r["task"],
                    "instruction": r["instruction"],
                    "version": r["version"],
                    "flagged": bool(r["flagged"]),
                    "labels": [],
                },
            )
            d["labels"].append(
                {
                    "segment": r["idx"] - 1,
                    "text": r["label"],
                    "source": r["label_source"],
                    "labeled_at": r["label_at"],
                }
            )
        out = {
            "format": f"{FORMAT_NAME}-labels",
            "schema_version": SCHEMA_VERSION,
            "suite": self._metadata.suite,
            "demos": demos,
        }
        if path is not None:
            Path(path).write_text(json.dumps(out, indent=2), encoding="utf-8")
        return out

    # -- image files ------------------------------------------------------------------------
    def _image_inside(self, rel: Any) -> Path | None:
        """A stored image path resolved (symlinks followed), or None when that leaves the
        library's image folder. Paths that leave it (``../``, absolute, symlinks out) are never
        handed out: the dashboard would serve whatever they point at."""
        if not isinstance(rel, str) or not rel or "\x00" in rel:
            return None
        images = getattr(self, "_images_real", None)
        if images is None:
            images = self._images_real = os.path.realpath(self.root / IMAGES_DIR) + os.sep
        try:
            target = os.path.realpath(self.root / rel)
        except (OSError, ValueError):
            return None
        if not target.startswith(images):
            log.warning("library %s: image path %r leaves %s; ignored", self.root, rel[:200], images)
            return None
        return Path(target)

    def known_image_files(self) -> frozenset[Path]:
        """Every stored image, resolved, that lies in the image folder (what may be served)."""
        with self._lock:
            rows = self._conn.execute("SELECT path FROM images").fetchall()
        return frozenset(p for r in rows if (p := self._image_inside(r[0])) is not None)

    # -- checks -----------------------------------------------------------------------------
    def missing_images(self) -> list[str]:
        """Image paths recorded in the database whose files are gone (a batch check)."""
        with self._lock:
            rows = self._conn.execute("SELECT path FROM images").fetchall()
        return [r[0] for r in rows if not (self.root / r[0]).is_file()]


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
    return Path(__file__).resolve().parents[2] / "assets" / "library"


def load_library(path: str | os.PathLike[str]) -> Library:
    """Open the library at ``path`` and read every demo (images stay as file paths)."""
    with LibraryStore.open(path) as store:
        return Library(root=store.root, metadata=store.metadata, demos=tuple(store.demos()))
