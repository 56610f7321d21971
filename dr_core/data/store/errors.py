"""The store's errors, and the translation of folder and disk failures into ones a user can act on."""

from __future__ import annotations

import errno
import os
from pathlib import Path

from dr_core.data.store.layout import DB_NAME
from dr_core.exceptions import LibraryError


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
