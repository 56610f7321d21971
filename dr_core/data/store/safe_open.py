"""Opening a file to hand it out (serve it over HTTP, copy it into a cache): once, checking
the file that was opened, never a database an open store uses.

POSIX record locks belong to the process, and closing *any* descriptor of a file drops every
lock the process holds on it. Opening and closing ``library.db`` anywhere in the dashboard
(through a hard link in the image folder, say) lets the next ``dr`` process believe no one has
the library open and delete its WAL file. So a file is first opened with ``O_PATH``: a handle
that reads nothing and whose close leaves locks alone (Linux). ``fstat`` on it and the path
the kernel reports for it (``/proc/self/fd/N``) decide; only an accepted file is reopened for
reading, through ``/proc/self/fd/N``, which reopens that inode, not the path. A symlink or
``..`` that leads elsewhere, or a file swapped for a symlink after any earlier check, is
judged by where the open really went, and what is read is what was judged.

Without ``O_PATH`` (not Linux) the file is stat-ed, opened, and the two identities compared:
a file swapped between the two calls is refused, but the swapped-in file was opened once.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from dataclasses import dataclass
from typing import BinaryIO

from dr_core.data.store.connection import open_database_ids
from dr_core.data.store.layout import DB_NAME
from dr_core.exceptions import LibraryError

_O_PATH = getattr(os, "O_PATH", 0)
_O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)
_O_NONBLOCK = getattr(os, "O_NONBLOCK", 0)
_PROC_FD = "/proc/self/fd"
_NOT_A_NAME = frozenset({"", ".", ".."})


class FileRefused(LibraryError):
    """A file that may not be handed out; the message says which and why."""


@dataclass(frozen=True)
class OpenedFile:
    """A checked file, open for reading: ``real`` is the path the open reached (symlinks and
    ``..`` followed by the kernel), ``size`` and ``mtime`` come from its ``fstat``."""

    file: BinaryIO
    real: str
    size: int
    mtime: float

    def close(self) -> None:
        self.file.close()


def plain_path(path: str) -> bool:
    """True for an absolute path with no empty, ``.`` or ``..`` part and no NUL: the form of
    every path the dashboard hands out. Anything else is a trick, refused before opening."""
    if not path.startswith("/") or "\x00" in path or path.startswith("//"):
        return False
    return not any(part in _NOT_A_NAME for part in path[1:].split("/"))


def _refusal(path: str, st: os.stat_result) -> str | None:
    """Why the file behind ``st`` may not be handed out, or None."""
    if not stat.S_ISREG(st.st_mode):
        return f"{path} is not a regular file"
    if (st.st_dev, st.st_ino) in open_database_ids():
        return f"{path} is a database file of a library open in this program"
    if st.st_nlink != 1:
        return (
            f"{path} has {st.st_nlink} hard links; hard-linked files are not served, as a hard link "
            "can be another name of a database this program holds open (copy a library with "
            "`cp -a`, not `cp -al`)"
        )
    return None


def _same(a: os.stat_result, b: os.stat_result) -> bool:
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def open_checked(path: str, allowed: Callable[[str], bool] | None = None) -> OpenedFile:
    """Open ``path`` for reading once the file it reaches is checked: a regular file with one
    link, not a database file of an open store, not named like one, and, when ``allowed`` is
    given, ``allowed(real path)`` is true.

    Raises:
        FileRefused: the file is missing or refused; the message says why.
    """
    if _O_PATH and os.path.isdir(_PROC_FD):
        return _open_by_handle(path, allowed)
    return _open_by_identity(path, allowed)


def _check(path: str, real: str, st: os.stat_result, allowed: Callable[[str], bool] | None) -> None:
    why = _refusal(path, st)
    if why is None and os.path.basename(real).startswith(DB_NAME):
        why = f"{path} leads to {real}, a library database"
    if why is None and allowed is not None and not allowed(real):
        why = f"{path} leads to {real}, which is not a file this program serves"
    if why is not None:
        raise FileRefused(why)


def _open_by_handle(path: str, allowed: Callable[[str], bool] | None) -> OpenedFile:
    try:
        handle = os.open(path, _O_PATH | _O_CLOEXEC)  # reads nothing; its close keeps locks
    except (OSError, ValueError) as e:
        raise FileRefused(f"{path}: {getattr(e, 'strerror', None) or e}") from None
    try:
        st = os.fstat(handle)
        real = os.readlink(f"{_PROC_FD}/{handle}")  # where the open went: symlinks, .. resolved
        _check(path, real, st, allowed)
        fd = os.open(f"{_PROC_FD}/{handle}", os.O_RDONLY | _O_CLOEXEC)  # the same inode again
    except OSError as e:
        raise FileRefused(f"{path}: {e.strerror or e}") from None
    finally:
        os.close(handle)
    return _wrap(fd, real, st)


def _open_by_identity(path: str, allowed: Callable[[str], bool] | None) -> OpenedFile:
    try:
        before = os.stat(path)
        real = os.path.realpath(path)
        _check(path, real, before, allowed)
        fd = os.open(path, os.O_RDONLY | _O_CLOEXEC | _O_NONBLOCK)
    except (OSError, ValueError) as e:
        raise FileRefused(f"{path}: {getattr(e, 'strerror', None) or e}") from None
    st = os.fstat(fd)
    if not _same(st, before):
        os.close(fd)
        raise FileRefused(f"{path} changed while it was opened")
    return _wrap(fd, real, st)


def _wrap(fd: int, real: str, st: os.stat_result) -> OpenedFile:
    try:
        if not _same(os.fstat(fd), st):  # /proc/self/fd/N reopens the inode; this cannot differ
            raise FileRefused(f"{real} changed while it was opened")
    except BaseException:
        os.close(fd)
        raise
    return OpenedFile(file=os.fdopen(fd, "rb"), real=real, size=st.st_size, mtime=st.st_mtime)
