"""Files and images the dashboard hands to Gradio reach its cache whole, and only checked ones.

Gradio caches an array image under a folder named by the hash of its bytes and rewrites that
file in place on every update. The Rollout tab re-sends its whole camera strip each poll, so a
browser could fetch a strip image while the next poll was truncating and rewriting it (h11:
"Too little data for declared Content-Length"). :func:`save_pil_to_cache` writes each one once,
through a temporary name and a rename.

A file path (a keyframe image, an export) is hashed and copied into the cache by Gradio,
which opens it by name. :func:`save_file_to_cache` opens it once instead, through
:func:`~dr_core.data.store.safe_open.open_checked`: never a database file of an open library
(opening and closing one drops SQLite's locks for the whole process), never a hard link, and a
path in a library's image folder must lead to a file inside that folder. The copy is made
from the handle that was checked.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

log = logging.getLogger("dr.ui.images")

_installed = False


class RefusedFileError(FileNotFoundError):
    """A file the cache will not copy. Gradio then hands out the original path, whose request
    the file guard (ui.files) refuses in turn: the image shows as missing, nothing else fails."""


def save_pil_to_cache(img: Any, cache_dir: str, name: str = "image", format: str = "webp") -> str:
    """Gradio's ``save_pil_to_cache`` with the same path, but the file is content-addressed, so
    an existing one is left alone, and a new one appears whole (temporary file + os.replace)."""
    from gradio.processing_utils import encode_pil_to_bytes, hash_bytes

    data = encode_pil_to_bytes(img, format)
    folder = Path(cache_dir) / hash_bytes(data)
    folder.mkdir(exist_ok=True, parents=True)
    path = (folder / f"{name}.{format}").resolve()
    if path.is_file() and path.stat().st_size == len(data):
        os.utime(path)  # Gradio's cache cleaner ages files by mtime: keep a reused one alive
        return str(path)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return str(path)


def save_file_to_cache(file_path: str | Path, cache_dir: str) -> str:
    """Gradio's ``save_file_to_cache`` (the same ``<cache>/<hash>/<name>`` path), but the source
    is opened once and checked, and hashed and copied from that handle."""
    from gradio import processing_utils
    from gradio_client.utils import strip_invalid_filename_characters

    from dr_core.data.store.images import open_image_folder_naming
    from dr_core.data.store.safe_open import FileRefused, open_checked

    path = os.path.abspath(str(file_path))
    folder = open_image_folder_naming(path)
    try:
        opened = open_checked(path, (lambda real: real.startswith(folder)) if folder else None)
    except FileRefused as e:
        log.warning("not copied into Gradio's cache: %s", str(e)[:500])
        raise RefusedFileError(str(e)) from None
    cache = Path(cache_dir)
    cache.mkdir(exist_ok=True, parents=True)
    name = strip_invalid_filename_characters(Path(path).name)
    fd, staging = tempfile.mkstemp(dir=cache, prefix=f".{name}.")
    try:
        sha = hashlib.sha256()
        sha.update(processing_utils.hash_seed)  # Gradio's own hash: the same cache folder names
        with opened.file as src, os.fdopen(fd, "wb") as dst:
            while chunk := src.read(1 << 20):
                sha.update(chunk)
                dst.write(chunk)
        target_dir = cache / sha.hexdigest()
        target_dir.mkdir(exist_ok=True)
        target = os.path.abspath(target_dir / name)
        if os.path.exists(target):
            os.utime(target)  # Gradio's cache cleaner ages files by mtime: keep a reused one alive
            os.unlink(staging)
        else:
            os.replace(staging, target)
    except BaseException:
        Path(staging).unlink(missing_ok=True)
        raise
    return target


def install() -> None:
    """Route Gradio's caching of array images and of files through :func:`save_pil_to_cache`
    and :func:`save_file_to_cache` (idempotent)."""
    global _installed
    if _installed:
        return
    from gradio import processing_utils

    processing_utils.save_pil_to_cache = save_pil_to_cache  # type: ignore[assignment]
    processing_utils.save_file_to_cache = save_file_to_cache  # type: ignore[assignment]
    _installed = True
