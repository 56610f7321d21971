"""Keyframe image files: writing them (PNG, WebP or JPEG) and checking stored paths before use.

A stored image path is only handed out when it stays inside ``<library>/images``: one that
leaves it (``../``, absolute, a symlink out) would let the dashboard serve whatever it points
at. The full check resolves every path with ``os.path.realpath`` (an ``lstat`` per path
component); a library has tens of thousands of images, so the usual path shape,
``images/<demo>/<file>`` with no symlink below the image folder, is checked against one
listing of its demo folder instead, and everything else still takes the full check.
"""

from __future__ import annotations

import logging
import os
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.data.records import Demo
from dr_core.data.store.connection import StoreBase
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


def _listing(folder: str) -> dict[str, bool] | None:
    """Entry name -> is a symlink, for a real folder ({} when it is missing); None when it is a
    symlink, not a folder or unreadable, which leaves the decision to the full check."""
    try:
        st = os.lstat(folder)
    except FileNotFoundError:
        return {}  # realpath of a path under a missing folder is that path: inside
    except (OSError, ValueError):
        return None
    if not stat.S_ISDIR(st.st_mode):
        return None
    try:
        with os.scandir(folder) as entries:
            return {e.name: e.is_symlink() for e in entries}
    except OSError:
        return None


def _plain_inside(rel: str, images: str, listings: dict[str, dict[str, bool] | None]) -> str | None:
    """The resolved path of ``images/<demo>/<file>`` when neither part is a symlink (what
    realpath would return), else None: the full check decides. ``images`` is the resolved
    image folder ending in a separator; ``listings`` caches one listing per demo folder."""
    parts = rel.split("/")
    if len(parts) != 3 or parts[0] != IMAGES_DIR or parts[1] in _NOT_A_NAME or parts[2] in _NOT_A_NAME:
        return None
    folder, name = parts[1], parts[2]
    if folder not in listings:
        listings[folder] = _listing(images + folder)
    entries = listings[folder]
    if entries is None or entries.get(name, False):  # a missing file resolves to itself
        return None
    return images + folder + os.sep + name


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
        listings: dict[str, dict[str, bool] | None] = {}
        out: list[str | None] = []
        for rel in rels:
            if not isinstance(rel, str) or not rel or "\x00" in rel:
                out.append(None)
                continue
            target = _plain_inside(rel, images, listings)
            out.append(target if target is not None else self._resolved_inside(rel, images))
        return out

    def _resolved_inside(self, rel: str, images: str) -> str | None:
        """The full check: realpath of the path, kept only when it starts with the image folder."""
        try:
            target = os.path.realpath(self.root / rel)
        except (OSError, ValueError):
            return None
        if not target.startswith(images):
            log.warning("library %s: image path %r leaves %s; ignored", self.root, rel[:200], images)
            return None
        return target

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
