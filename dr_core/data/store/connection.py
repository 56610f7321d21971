"""The open connection: one lock, one transaction at a time, and the file-identity check.

Every write is one ``BEGIN IMMEDIATE`` transaction (see :class:`StoreBase._Tx`). Before and
after it the store checks that ``library.db`` and its WAL file are still the files (device,
inode) this connection opened: one deleted or replaced by another process would swallow every
further write, so from then on writes are refused with :class:`LibraryReplacedError`.
"""

from __future__ import annotations

import json
import logging
import os
import sqlite3
import threading
import weakref
from pathlib import Path
from typing import Self

from dr_core.data.store.errors import (
    DemoNotFoundError,
    LabelConflictError,
    LibraryReplacedError,
    _folder_error,
)
from dr_core.data.store.layout import DB_NAME
from dr_core.data.store.metadata import LibraryMetadata
from dr_core.decompose.skills.labels import Vocabulary, default_vocabulary
from dr_core.exceptions import LibraryError

log = logging.getLogger("dr.store")

# Every store open in this process: code that opens files to hand them out asks which inodes
# are their databases (see safe_open.py), since opening and closing one drops SQLite's locks.
_OPEN_STORES: weakref.WeakSet[StoreBase] = weakref.WeakSet()
_OPEN_STORES_LOCK = threading.Lock()
_DB_FILES = (DB_NAME, f"{DB_NAME}-wal", f"{DB_NAME}-shm", f"{DB_NAME}-journal")


def _file_id(path: Path) -> tuple[int, int] | None:
    """(device, inode) of ``path``, or None when it is missing."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    return (st.st_dev, st.st_ino)


def open_stores() -> list[StoreBase]:
    """Every store open in this process."""
    with _OPEN_STORES_LOCK:
        return list(_OPEN_STORES)


def open_database_ids() -> frozenset[tuple[int, int]]:
    """(device, inode) of every database file of every store open in this process."""
    return frozenset().union(*(s.database_file_ids() for s in open_stores()))


class StoreBase:
    """What every part of :class:`~dr_core.data.store.LibraryStore` shares: the folder, the
    connection behind its lock, the metadata and the vocabulary, and write transactions.

    Safe to share between threads (one connection behind a lock); several processes may open
    the same library (SQLite WAL).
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
        self._images_real: str | None = None  # the image folder, resolved once (see images.py)
        with _OPEN_STORES_LOCK:
            _OPEN_STORES.add(self)

    def close(self) -> None:
        with _OPEN_STORES_LOCK:
            _OPEN_STORES.discard(self)
        with self._lock:
            self._conn.close()

    def database_file_ids(self) -> set[tuple[int, int]]:
        """(device, inode) of library.db and its WAL, shared-memory and journal files: the
        ones this connection opened and the ones there now."""
        ids = {self._db_id, self._wal_id} | {_file_id(self.root / name) for name in _DB_FILES}
        return {i for i in ids if i is not None}

    def __enter__(self) -> Self:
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
        def __init__(self, store: StoreBase):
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

    def _tx(self) -> StoreBase._Tx:
        return StoreBase._Tx(self)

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

    # -- optimistic concurrency -------------------------------------------------------------
    def _check_version(self, c: sqlite3.Connection, demo_id: str, expected: int | None) -> int:
        row = c.execute("SELECT version FROM demos WHERE id = ?", (demo_id,)).fetchone()
        if row is None:
            raise DemoNotFoundError(f"no demo {demo_id!r} in the library at {self.root}")
        if expected is not None and int(expected) != row[0]:
            raise LabelConflictError(demo_id, int(expected), row[0])
        return int(row[0])
