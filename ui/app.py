"""Assemble the dashboard's tabs into one Gradio app."""

from __future__ import annotations

from pathlib import Path

import gradio as gr

from ui import images
from ui.context import UIContext
from ui.tabs import evaluation, library, retrieval, robot, rollout, settings

TITLE = "Decompose & Recompose"
# The robot's stop button must be impossible to miss.
CSS = (
    "#xarm-stop {background: #c62828 !important; color: #fff !important; font-size: 22px; min-height: 64px;}"
    # A keyframe fills its panel, so a 128 px feature image is scaled up rather than shown tiny.
    " #kf-image img {width: 100%; height: 100%; object-fit: contain;}"
)


def build_app(ctx: UIContext) -> gr.Blocks:
    """The dashboard over ``ctx.ws``'s library. Launch with :func:`launch_kwargs`."""
    images.install()  # array images (the rollout's camera strip) reach the cache whole
    with gr.Blocks(title=TITLE) as app:
        gr.Markdown(f"## {TITLE} · library `{ctx.ws.root}` · {len(ctx.ws.demos())} demos")
        with gr.Tab("Library and labels", id="library"):
            library.build(ctx, app)
        with gr.Tab("Retrieval and prompt", id="retrieval"):
            retrieval.build(ctx)
        with gr.Tab("Rollout", id="rollout"):
            rollout.build(ctx)
        with gr.Tab("Evaluation", id="evaluation"):
            evaluation.build(ctx, app)
        with gr.Tab("Real robot and import", id="robot"):
            robot.build(ctx)
        with gr.Tab("Settings", id="settings"):
            settings.build(ctx)
    return app


SHARE_NEEDS_LOGIN = (
    "sharing (--share or GRADIO_SHARE=true) opens a public gradio.live link to this dashboard: "
    "pass --auth user:password (or set DR_AUTH) as well, or leave sharing off and use ssh port forwarding"
)
READY_LIMIT_S = 300.0  # how long app.py waits for its own page to answer (a busy machine is slow)


def launch_kwargs(ctx: UIContext, share: bool = False) -> dict:
    """What Gradio 6 takes at launch rather than in Blocks(): the page head (shortcuts), which
    files it may serve (only the library's known images and the app's own files, through
    ui.files: never library.db or its WAL, whose opening breaks SQLite's locks in this
    process), and sharing, always explicit (``share``: a public link, only with a login), so
    GRADIO_SHARE in the environment never opens one.

    Gradio's start-up self-check is off: it sends one HEAD to the page with a 3 s timeout, and
    on a timeout fails the launch with "When localhost is not accessible, a shareable link
    must be created". That check finds hosts where localhost is unreachable (Colab); on a busy
    machine the page is merely slow. :func:`wait_until_serving` waits for it instead.
    """
    import inspect

    from gradio.utils import get_upload_folder

    from dr_core.data.store import DB_NAME, IMAGES_DIR
    from ui.files import ServedFiles, guard_middleware

    if share and not getattr(ctx, "auth_enabled", False):
        raise ValueError(SHARE_NEEDS_LOGIN)
    images.install()  # file paths reach Gradio's cache only through the checked open
    root = Path(ctx.ws.root).resolve()
    served = ServedFiles(lambda: ctx.ws.store, [Path(get_upload_folder()), Path(ctx.export_dir)])
    kwargs = {
        "head": library.SHORTCUTS_JS,
        "theme": gr.themes.Soft(),
        "css": CSS,
        "share": share,
        "allowed_paths": [str(root / IMAGES_DIR), str(ctx.export_dir)],
        "blocked_paths": [str(root / f"{DB_NAME}{s}") for s in ("", "-wal", "-shm", "-journal")],
        "app_kwargs": {"middleware": [guard_middleware(served)]},
    }
    if "_frontend" in inspect.signature(gr.Blocks.launch).parameters:
        kwargs["_frontend"] = False  # the self-check's only switch (see the docstring)
    return kwargs


def wait_until_serving(url: str, limit_s: float = READY_LIMIT_S) -> None:
    """Return once ``url`` answers as Gradio's self-check wants it to (200, a redirect, or 401
    behind a login), retrying with a generous timeout; SystemExit after ``limit_s``."""
    import time

    import httpx

    deadline = time.monotonic() + limit_s
    last = "no answer"
    while True:
        try:
            # Loopback: no proxy from the environment; a local certificate is not checked.
            status = httpx.head(url, timeout=min(60.0, limit_s), trust_env=False, verify=False).status_code
            if status in (200, 401, 301, 302, 303, 307, 308):
                return
            last = f"HTTP {status}"
        except httpx.HTTPError as e:
            last = f"{type(e).__name__}: {e}"
        if time.monotonic() >= deadline:
            raise SystemExit(f"the dashboard did not answer on {url} within {limit_s:.0f} s ({last})")
        time.sleep(1.0)
