"""Images the dashboard hands to Gradio as arrays are written once and atomically.

Gradio caches an array image under a folder named by the hash of its bytes and rewrites that
file in place on every update. The Rollout tab re-sends its whole camera strip each poll, so a
browser could fetch a strip image while the next poll was truncating and rewriting it (h11:
"Too little data for declared Content-Length"). Gradio already copies *files* into its cache
through a temporary name and a rename; :func:`install` gives array images the same treatment.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

_installed = False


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


def install() -> None:
    """Route Gradio's array-image caching through :func:`save_pil_to_cache` (idempotent)."""
    global _installed
    if _installed:
        return
    from gradio import processing_utils

    processing_utils.save_pil_to_cache = save_pil_to_cache  # type: ignore[assignment]
    _installed = True
