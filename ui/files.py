"""Which files the dashboard serves, and serving them: the library's known images and the
app's own files (Gradio's upload/cache folder, exports), nothing else.

Gradio's ``/gradio_api/file=<path>`` route opens whatever path it is given, by name, after its
own checks. Two things went wrong with letting it: a hard link to ``library.db`` planted as an
image was served, and opening and closing it in this process dropped SQLite's locks (another
``dr`` process then deleted the WAL file the dashboard still wrote to); and a check that
resolved the path could pass while Gradio then opened another file (``S/../x`` normalised
differently, a symlink swapped in between). So :class:`FileGuard`, an ASGI middleware in front
of every file route, answers those routes itself: it opens the file once
(:func:`~dr_core.data.store.safe_open.open_checked`: ``O_PATH`` first, so a database is never
really opened), checks the file that was opened, and streams that handle. Gradio's route
never sees a file request.
"""

from __future__ import annotations

import email.utils
import logging
import mimetypes
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import quote

from dr_core.data.store import DB_NAME, IMAGES_DIR
from dr_core.data.store.safe_open import FileRefused, OpenedFile, open_checked, plain_path

log = logging.getLogger("dr.ui.files")

# The file routes of Gradio 6 (and the deprecated spelling), after any root path.
_FILE_ROUTES = ("/gradio_api/file=", "/gradio_api/file/", "/file=")
_REFRESH_S = 1.0  # at most one re-read of the store's image list per second on a miss
_CHUNK = 256 * 1024
# Shown inline; any other type is sent as a download, as Gradio's own file route does.
_INLINE_TYPES = frozenset(
    {"image/png", "image/jpeg", "image/webp", "image/gif", "video/mp4", "video/webm", "audio/wav"}
)


class ServedFiles:
    """The decision: may the file a request names be served, and the file itself, open.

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

    def servable(self, real: str) -> bool:
        """May the file at ``real`` (a path with every symlink and ``..`` resolved) be served?"""
        path = Path(real)
        if any(path.is_relative_to(r) for r in self.extra_roots):
            return True
        try:
            images = (Path(self._store_now().root) / IMAGES_DIR).resolve()
        except Exception:  # a store being closed or reopened: serve nothing of it for now
            log.exception("could not find the library's image folder")
            return False
        if not path.is_relative_to(images):
            return False
        return path in self._known_images(False) or path in self._known_images(True)

    def open(self, requested: str) -> OpenedFile | None:
        """The file ``requested`` names, open and checked, or None when it may not be served."""
        if not plain_path(requested) or os.path.basename(requested).startswith(DB_NAME):
            log.warning("refused file request %r", requested[:300])
            return None
        try:
            return open_checked(requested, self.servable)
        except FileRefused as e:
            log.warning("refused file request: %s", str(e)[:500])
            return None


def requested_file(path: str) -> str | None:
    """The file path a request for ``path`` (the ASGI path, already %-decoded) asks for."""
    for route in _FILE_ROUTES:
        i = path.find(route)
        if i >= 0:
            return path[i + len(route) :]  # the path Gradio's route sees (decoded once)
    return None


def _byte_range(header: str, size: int) -> tuple[int, int] | None | bool:
    """(first, last) byte of a single ``Range: bytes=...`` request; None when there is none (or
    several, or it is malformed: the whole file is sent); False when it cannot be satisfied."""
    unit, _, spec = header.strip().partition("=")
    if unit.strip().lower() != "bytes" or "," in spec or "-" not in spec:
        return None
    first_s, _, last_s = (p.strip() for p in spec.partition("-"))
    if not (first_s.isdigit() or first_s == "") or not (last_s.isdigit() or last_s == ""):
        return None
    if first_s == "":
        if not last_s or int(last_s) == 0:
            return False
        return max(0, size - int(last_s)), size - 1
    first = int(first_s)
    last = min(int(last_s), size - 1) if last_s else size - 1
    if first >= size or last < first:
        return False
    return first, last


def _headers(opened: OpenedFile, extra: list[tuple[bytes, bytes]]) -> list[tuple[bytes, bytes]]:
    name = os.path.basename(opened.real)
    kind = mimetypes.guess_type(name)[0]
    inline = kind in _INLINE_TYPES
    media = kind if inline else "application/octet-stream"
    disposition = "inline" if inline else "attachment"
    quoted = quote(name)
    filename = f'filename="{name}"' if quoted == name else f"filename*=utf-8''{quoted}"
    return [
        (b"content-type", media.encode()),
        (b"content-disposition", f"{disposition}; {filename}".encode()),
        (b"accept-ranges", b"bytes"),
        (b"last-modified", email.utils.formatdate(opened.mtime, usegmt=True).encode()),
        (b"x-content-type-options", b"nosniff"),
        *extra,
    ]


async def _plain(send: Any, status: int, text: str, headers: list[tuple[bytes, bytes]] | None = None) -> None:
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [(b"content-type", b"text/plain; charset=utf-8"), *(headers or [])],
        }
    )
    await send({"type": "http.response.body", "body": text.encode()})


async def _send_file(opened: OpenedFile, scope: dict[str, Any], send: Any) -> None:
    """Send the open file (or the one byte range asked for) as the response."""
    import anyio

    size = opened.size
    wanted = None
    for key, value in scope.get("headers", []):
        if key.lower() == b"range":
            wanted = _byte_range(value.decode("latin-1"), size)
    if wanted is False:
        await _plain(send, 416, "Range not satisfiable", [(b"content-range", f"bytes */{size}".encode())])
        return
    first, last = wanted if wanted else (0, size - 1)
    length = max(0, last - first + 1)
    extra = [(b"content-length", str(length).encode())]
    if wanted:
        extra.append((b"content-range", f"bytes {first}-{last}/{size}".encode()))
    await send(
        {"type": "http.response.start", "status": 206 if wanted else 200, "headers": _headers(opened, extra)}
    )
    if scope.get("method") == "HEAD" or length == 0:
        await send({"type": "http.response.body", "body": b""})
        return
    if first:
        opened.file.seek(first)
    left = length
    while left > 0:
        chunk = await anyio.to_thread.run_sync(opened.file.read, min(_CHUNK, left))
        if not chunk:  # the file shrank after it was opened: end the body short, not padded
            break
        left -= len(chunk)
        await send({"type": "http.response.body", "body": chunk, "more_body": left > 0})
    if left > 0:
        await send({"type": "http.response.body", "body": b"", "more_body": False})


async def _logged_in(scope: dict[str, Any]) -> bool:
    """Does the request pass the app's login (always, when the app has none)?"""
    app = scope.get("app")
    check: Callable[..., Any] | None = getattr(app, "is_authenticated", None)
    if check is None:  # not Gradio's App: refuse unless it clearly has no login
        return getattr(app, "auth", None) is None and getattr(app, "auth_dependency", None) is None
    from starlette.requests import Request

    return bool(await check(Request(scope)))


class FileGuard:
    """ASGI middleware: answers every file request itself, from the checked open file
    (:meth:`ServedFiles.open`), with 404 for any file that may not be served."""

    def __init__(self, app: Callable[..., Any], served: ServedFiles):
        self.app = app
        self.served = served

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        target = requested_file(scope.get("path", "")) if scope.get("type") == "http" else None
        if target is None:
            await self.app(scope, receive, send)
            return
        if scope.get("method") not in ("GET", "HEAD"):
            await _plain(send, 405, "Method not allowed", [(b"allow", b"GET, HEAD")])
            return
        if not await _logged_in(scope):
            await _plain(send, 401, "Not authenticated")
            return
        import anyio

        opened = await anyio.to_thread.run_sync(self.served.open, target)
        if opened is None:
            await _plain(send, 404, "Not found")
            return
        try:
            await _send_file(opened, scope, send)
        finally:
            opened.close()


def guard_middleware(served: ServedFiles) -> Any:
    """The Starlette ``Middleware`` entry for ``launch(app_kwargs={"middleware": [...]})``."""
    from starlette.middleware import Middleware

    return Middleware(FileGuard, served=served)
