"""Where the default library lives.

``$DR_LIBRARY`` if set; otherwise the working copy in the user cache
(``$XDG_CACHE_HOME/decompose-recompose/library``), which is made from the library shipped in
``assets/library`` on first use, so label edits never change the shipped files. When a new
release ships another library, the old working copy is kept beside it (``library-<stamp>``,
with its edits) and a fresh copy is made.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sqlite3
import sys
import time
from pathlib import Path

from dr_core.data.store import shipped_library_path
from dr_core.exceptions import LibraryError

SHIPPED_LIBRARY = shipped_library_path()


def cache_library_path() -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "decompose-recompose" / "library"


SHIPPED_STAMP = ".shipped-from"  # in a working copy: the fingerprint of the library it came from


def library_fingerprint(root: Path) -> str:
    """A content hash of a library's database (what changes when a release ships a new one)."""
    h = hashlib.sha256()
    with open(root / "library.db", "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def copy_library(src: Path, dst: Path) -> Path:
    """Copy a library directory; the database goes through SQLite's backup, so a copy taken
    while another process writes is consistent."""
    if (dst / "library.db").exists():
        raise LibraryError(f"{dst} already holds a library; remove it first or pick another folder")
    tmp = dst.with_name(dst.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("library.db*", "features"))
    with sqlite3.connect(src / "library.db") as a, sqlite3.connect(tmp / "library.db") as b:
        a.backup(b)
    tmp.replace(dst)  # the working copy appears whole or not at all
    return dst


def default_library_path() -> Path:
    """The library the dashboard and CLI use when none is given (see the module docstring)."""
    env = os.environ.get("DR_LIBRARY")
    if env:
        path = Path(env)
        if not (path / "library.db").exists():
            raise LibraryError(f"DR_LIBRARY points to {path}, which holds no library (library.db)")
        return path
    work = cache_library_path()
    shipped = (SHIPPED_LIBRARY / "library.db").exists()
    if (work / "library.db").exists():
        stamp = work / SHIPPED_STAMP
        if not shipped or (
            stamp.is_file() and stamp.read_text().strip() == library_fingerprint(SHIPPED_LIBRARY)
        ):
            return work
        # Another shipped library (or a copy from before stamps): keep the old copy, edits and all.
        kept = work.with_name(f"library-{time.strftime('%Y%m%d-%H%M%S')}")
        work.replace(kept)
        print(
            f"note: the shipped library changed; your previous working copy is kept in {kept}",
            file=sys.stderr,
        )
    if shipped:
        work.parent.mkdir(parents=True, exist_ok=True)
        copy_library(SHIPPED_LIBRARY, work)
        (work / SHIPPED_STAMP).write_text(library_fingerprint(SHIPPED_LIBRARY) + "\n")
        return work
    raise LibraryError(
        f"no library found (looked in {work} and {SHIPPED_LIBRARY}); build one with "
        f"`dr build-library --tasks seen --episodes-per-task 5 --out {work}`"
    )
