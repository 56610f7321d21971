"""The database schema: creating a library's tables and checking an existing one on opening.

A library carries ``schema_version``; this dr_core reads exactly :data:`SCHEMA_VERSION` and
refuses others with :class:`LibraryVersionError` (there is one version so far, so there is no
migration to run: a future version adds its step here, next to the check).
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

from dr_core.data.store.errors import (
    LibraryCorruptError,
    LibraryNotFoundError,
    LibraryVersionError,
    NotALibraryError,
    _folder_error,
)
from dr_core.data.store.layout import DB_NAME, IMAGES_DIR
from dr_core.data.store.metadata import LibraryMetadata
from dr_core.exceptions import LibraryError

SCHEMA_VERSION = 1
FORMAT_NAME = "dr-library"
_TABLES = frozenset({"demos", "keyframes", "images", "label_history"})  # besides meta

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


def connect(db: Path) -> sqlite3.Connection:
    """A connection in autocommit mode: the store opens every transaction itself (see _Tx)."""
    conn = sqlite3.connect(str(db), check_same_thread=False, timeout=10.0, isolation_level=None)
    conn.row_factory = sqlite3.Row
    conn.execute("PRAGMA foreign_keys = ON")
    return conn


def create_database(root: Path, metadata: LibraryMetadata) -> tuple[sqlite3.Connection, LibraryMetadata]:
    """Create the folder, its image folder and a WAL database with the schema and metadata in
    ``root`` (missing or empty directory); returns the connection and the stored metadata."""
    if root.exists() and not root.is_dir():
        raise NotALibraryError(f"{root} exists and is not a directory")
    if root.is_dir() and any(root.iterdir()):
        if (root / DB_NAME).exists():
            raise LibraryError(f"{root} already holds a library; open it with LibraryStore.open")
        raise NotALibraryError(f"{root} is not empty and holds no library; choose an empty or new directory")
    try:
        root.mkdir(parents=True, exist_ok=True)
        (root / IMAGES_DIR).mkdir(exist_ok=True)
        conn = connect(root / DB_NAME)
    except (OSError, sqlite3.Error) as e:
        raise (_folder_error(e, root) or LibraryError(f"cannot create a library in {root}: {e}")) from None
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
        raise (_folder_error(e, root) or LibraryError(f"cannot create a library in {root}: {e}")) from None
    except Exception:
        conn.close()
        raise
    return conn, meta


def open_database(root: Path) -> tuple[sqlite3.Connection, LibraryMetadata]:
    """Open the library database in ``root``; clear errors for a missing, foreign, corrupt or
    other-version one."""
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
        conn = connect(db)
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
        missing = _TABLES - tables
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
    return conn, metadata
