"""The library store: one directory holding an SQLite database and the keyframe images.

Layout::

    <library>/library.db        SQLite (WAL mode): metadata, demos, keyframes, labels,
                                label history, flags
    <library>/images/<demo>/     image files (PNG, WebP or JPEG), one per keyframe and camera

Every write is one transaction (a demo with its keyframes and images lands whole or not at
all). Each demo carries a ``version`` that every label or flag change bumps; writers pass the
version they read (``expected_version``) and a stale one is refused with
:class:`LabelConflictError` (optimistic concurrency for the dashboard). Label history records
who or what set each label, when, and the previous value, and can be undone.

The store is split by job (one module each, composed into :class:`LibraryStore` in
library.py); every name is re-exported here, so ``from dr_core.data.store import X`` is the
one import callers use.
"""

from __future__ import annotations

from dr_core.data.store.connection import StoreBase, _file_id
from dr_core.data.store.demos import DemoSummary, _check_id
from dr_core.data.store.errors import (
    DemoNotFoundError,
    LabelConflictError,
    LibraryCorruptError,
    LibraryDiskFullError,
    LibraryNotFoundError,
    LibraryReadOnlyError,
    LibraryReplacedError,
    LibraryVersionError,
    NotALibraryError,
    _folder_error,
)
from dr_core.data.store.history import LabelHistoryEntry
from dr_core.data.store.images import IMAGE_FORMATS, _save_png
from dr_core.data.store.layout import DB_NAME, IMAGES_DIR
from dr_core.data.store.library import Library, LibraryStore, load_library, shipped_library_path
from dr_core.data.store.metadata import LibraryMetadata, TaskMeta
from dr_core.data.store.schema import FORMAT_NAME, SCHEMA_VERSION

__all__ = [
    "DB_NAME",
    "FORMAT_NAME",
    "IMAGES_DIR",
    "IMAGE_FORMATS",
    "SCHEMA_VERSION",
    "DemoNotFoundError",
    "DemoSummary",
    "LabelConflictError",
    "LabelHistoryEntry",
    "Library",
    "LibraryCorruptError",
    "LibraryDiskFullError",
    "LibraryMetadata",
    "LibraryNotFoundError",
    "LibraryReadOnlyError",
    "LibraryReplacedError",
    "LibraryStore",
    "LibraryVersionError",
    "NotALibraryError",
    "StoreBase",
    "TaskMeta",
    "_check_id",
    "_file_id",
    "_folder_error",
    "_save_png",
    "load_library",
    "shipped_library_path",
]
