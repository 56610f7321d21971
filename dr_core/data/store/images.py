"""Keyframe image files: writing them (PNG, WebP or JPEG) and checking stored paths before use.

A stored image path is only handed out when it stays inside ``<library>/images``: one that
leaves it (``../``, absolute, a symlink out) would let the dashboard serve whatever it points
at. The full check resolves every path with ``os.path.realpath`` (an ``lstat`` per path
component); a library has tens of thousands of images, so the usual path shape,
``images/<demo>/<file>`` with no symlink below the image folder, is checked against one
listing of its demo folder instead, and everything else still takes the full check.

A stored path whose file is one of an open library's database files (a hard link to
``library.db`` planted as an image) is never handed out either: whoever opened and closed it in
this process (the dashboard's file route, an encoder reading pixels) would drop SQLite's locks
on the database. The listing already holds each entry's inode, so this costs no extra call;
the check at the moment a file is opened for serving is in safe_open.py.
"""

from __future__ import annotations

import logging
import os
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal

import numpy as np

from dr_core.data.records import Demo
from dr_core.data.store.connection import StoreBase, open_database_ids, open_stores
from dr_core.data.store.errors import _folder_error
from dr_core.data.store.layout import IMAGES_DIR
from dr_core.exceptions import LibraryError

log = logging.getLogger("dr.store")

IMAGE_FORMATS = ("png", "webp", "jpeg")  # png lossless; webp/jpeg lossy, a tenth of the size
_NOT_A_NAME = frozenset({"", ".", ".."})  # path parts that are no plain file or folder name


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


def check_image_format(image_format: str) -> None:
    if image_format not in IMAGE_FORMATS:
        raise LibraryError(f"unknown image format {image_format!r}; valid: {', '.join(IMAGE_FORMATS)}")


_Listing = tuple[int, dict[str, tuple[bool, int]]]  # (device, name -> (is a symlink, inode))


def _listing(folder: str) -> _Listing | None:
    """The folder's device and, per entry name, (is a symlink, inode), for a real folder (no
    entries when it is missing); None when it is a symlink, not a folder or unreadable, which
    leaves the decision to the full check."""
    try:
        st = os.lstat(folder)
    except FileNotFoundError:
        return (0, {})  # realpath of a path under a missing folder is that path: inside
    except (OSError, ValueError):
        return None
    if not stat.S_ISDIR(st.st_mode):
        return None
    try:
        with os.scandir(folder) as entries:
            return (st.st_dev, {e.name: (e.is_symlink(), e.inode()) for e in entries})
    except OSError:
        return None


def _plain_inside(
    rel: str, images: str, listings: dict[str, _Listing | None], databases: frozenset[tuple[int, int]]
) -> str | Literal[False] | None:
    """The resolved path of ``images/<demo>/<file>`` when neither part is a symlink (what
    realpath would return), False when that file is one of ``databases`` (device, inode), else
    None: the full check decides. ``images`` is the resolved image folder ending in a
    separator; ``listings`` caches one listing per demo folder."""
    parts = rel.split("/")
    if len(parts) != 3 or parts[0] != IMAGES_DIR or parts[1] in _NOT_A_NAME or parts[2] in _NOT_A_NAME:
        return None
    folder, name = parts[1], parts[2]
    if folder not in listings:
        listings[folder] = _listing(images + folder)
    listing = listings[folder]
    if listing is None:
        return None
    device, entries = listing
    is_link, inode = entries.get(name, (False, -1))  # a missing file resolves to itself
    if is_link:
        return None
    if (device, inode) in databases:
        return False
    return images + folder + os.sep + name


def open_image_folder_naming(path: str) -> str | None:
    """The resolved image folder (ending in a separator) of the open library whose image
    folder ``path`` lies in, as written or resolved; None when it names no such folder."""
    path = os.path.abspath(path)
    for store in open_stores():
        if not isinstance(store, ImageFiles):
            continue
        real = store._images_real_dir()
        if path.startswith(real) or path.startswith(os.path.abspath(store.root / IMAGES_DIR) + os.sep):
            return real
    return None


class ImageFiles(StoreBase):
    """Image files of the library: the temporary folder a new demo's images go to, and the
    check every stored path passes before it is used or served."""

    def _write_images(self, demo: Demo, tmp: Path, image_format: str) -> list[tuple[str, int, str, str]]:
        """Write the demo's in-memory images into ``tmp`` (renamed to ``images/<demo>`` inside
        the demo's transaction); returns the ``images`` rows, file paths kept as given."""
        rows_img: list[tuple[str, int, str, str]] = []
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
        return rows_img

    def _images_real_dir(self) -> str:
        """The image folder resolved (symlinks followed) once, ending in a separator."""
        if self._images_real is None:
            self._images_real = os.path.realpath(self.root / IMAGES_DIR) + os.sep
        return self._images_real

    def _images_inside(self, rels: Iterable[Any]) -> list[str | None]:
        """Each stored image path resolved (symlinks followed), or None where that leaves the
        library's image folder. Demo folders are listed afresh on every call, so a symlink
        planted since the last call is seen."""
        images = self._images_real_dir()
        databases = open_database_ids()
        listings: dict[str, _Listing | None] = {}
        out: list[str | None] = []
        for rel in rels:
            if not isinstance(rel, str) or not rel or "\x00" in rel:
                out.append(None)
                continue
            target = _plain_inside(rel, images, listings, databases)
            if target is False:
                self._warn_database(rel)
                out.append(None)
            else:
                out.append(target if target is not None else self._resolved_inside(rel, images, databases))
        return out

    def _resolved_inside(self, rel: str, images: str, databases: frozenset[tuple[int, int]]) -> str | None:
        """The full check: realpath of the path, kept only when it starts with the image folder
        and is not a database file."""
        try:
            target = os.path.realpath(self.root / rel)
        except (OSError, ValueError):
            return None
        if not target.startswith(images):
            log.warning("library %s: image path %r leaves %s; ignored", self.root, rel[:200], images)
            return None
        try:
            st = os.stat(target)
        except (OSError, ValueError):
            return target  # a missing file inside is still inside (missing_images reports it)
        if (st.st_dev, st.st_ino) in databases:
            self._warn_database(rel)
            return None
        return target

    def _warn_database(self, rel: str) -> None:
        log.warning(
            "library %s: image path %r is a database file of an open library (a hard link?); ignored",
            self.root,
            rel[:200],
        )

    def _image_inside(self, rel: Any) -> Path | None:
        """A stored image path resolved (symlinks followed), or None when that leaves the
        library's image folder. Paths that leave it (``../``, absolute, symlinks out) are never
        handed out: the dashboard would serve whatever they point at."""
        target = self._images_inside([rel])[0]
        return None if target is None else Path(target)

    def known_image_files(self) -> frozenset[Path]:
        """Every stored image, resolved, that lies in the image folder (what may be served)."""
        with self._lock:
            rows = self._conn.execute("SELECT path FROM images").fetchall()
        return frozenset(Path(p) for p in self._images_inside(r[0] for r in rows) if p is not None)

    def missing_images(self) -> list[str]:
        """Image paths recorded in the database whose files are gone (a batch check)."""
        with self._lock:
            rows = self._conn.execute("SELECT path FROM images").fetchall()
        return [r[0] for r in rows if not (self.root / r[0]).is_file()]
