"""Which files the dashboard serves: the library's known images and Gradio's own copies, nothing else.

Gradio's ``/gradio_api/file=<path>`` route serves any file under ``allowed_paths``. Allowing the
library folder served ``library.db`` itself, and a plain open + close of the database inside
the dashboard process drops SQLite's POSIX locks for the whole process (another ``dr`` process
then deletes the WAL file the dashboard still writes to). :class:`FileGuard` is an ASGI
middleware in front of every file route: after resolving symlinks, a request is served only
for an image the store knows, inside the library's ``images/`` folder, or for a file in
Gradio's upload/cache folder or the export folder; everything else gets 404 before Gradio
opens anything.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dr_core.data.store import DB_NAME, IMAGES_DIR

log = logging.getLogger("dr.ui.files")

# The file routes of Gradio 6 (and the deprecated spelling), after any root path.
_FILE_ROUTES = ("/gradio_api/file=", "/gradio_api/file/", "/file=")
_REFRESH_S = 1.0  # at most one re-read of the store's image list per second on a miss


class ServedFiles:
    """The decision: may ``path`` (as requested) be served?

    Args:
        store: the library store (``known_image_files()``), or a callable returning it.
        extra_roots: folders whose files the app itself creates (Gradio's cache, exports).
    """

    def __init__(self, store: Any, extra_roots: list[Path]):
        self._store = store
        self.extra_roots = [Path(r).resolve() for r in extra_roots]
        self._known: frozenset[Path] = frozenset()
        self._loaded_at = -1e9
        self._lock = threading.Lock()

    def _store_now(self) -> Any:
        return self._store() if callable(self._store) else self._store

    def _known_images(self, refresh: bool) -> frozenset[Path]:
        with self._lock:
            now = time.monotonic()
            if refresh and now - self._loaded_at >= _REFRESH_S:
                try:
                    self._known = self._store_now().known_image_files()
                except Exception:  # a store being closed or reopened: keep the last list
                    log.exception("could not read the library's image list")
                self._loaded_at = now
            return self._known

    def allows(self, requested: str) -> bool:
        if not requested or "\x00" in requested or "://" in requested or requested.startswith("//"):
            return False
        try:
            real = Path(requested).resolve()
        except (OSError, RuntimeError, ValueError):
            return False
        if real.name.startswith(DB_NAME):  # library.db, -wal, -shm, -journal: never
            return False
        if any(real.is_relative_to(r) for r in self.extra_roots) and real.is_file():
            return True
        store = self._store_now()
        images = (Path(store.root) / IMAGES_DIR).resolve()
        if not real.is_relative_to(images):
            return False
        return real in self._known_images(False) or real in self._known_images(True)


def requested_file(path: str) -> str | None:
    """The file path a request for ``path`` (the ASGI path, already %-decoded) asks for."""
    for route in _FILE_ROUTES:
        i = path.find(route)
        if i >= 0:
            return path[i + len(route) :]  # the path Gradio's route sees (decoded once)
    return None


class FileGuard:
    """ASGI middleware: 404 for every file request :class:`ServedFiles` does not allow."""

    def __init__(self, app: Callable[..., Any], served: ServedFiles):
        self.app = app
        self.served = served

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope.get("type") == "http":
            target = requested_file(scope.get("path", ""))
            if target is not None and not self.served.allows(target):
                log.warning("refused file request %r", target[:300])
                await send(
                    {
                        "type": "http.response.start",
                        "status": 404,
                        "headers": [(b"content-type", b"text/plain; charset=utf-8")],
                    }
                )
                await send({"type": "http.response.body", "body": b"Not found"})
                return
        await self.app(scope, receive, send)


def guard_middleware(served: ServedFiles) -> Any:
    """The Starlette ``Middleware`` entry for ``launch(app_kwargs={"middleware": [...]})``."""
    from starlette.middleware import Middleware

    return Middleware(FileGuard, served=served)
