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


def launch_kwargs(ctx: UIContext) -> dict:
    """What Gradio 6 takes at launch rather than in Blocks(): the page head (shortcuts), and
    which files it may serve: only the library's known images and exports (ui.files), never
    library.db or its WAL (serving them breaks SQLite's locks in this process)."""
    from gradio.utils import get_upload_folder

    from dr_core.data.store import DB_NAME, IMAGES_DIR
    from ui.files import ServedFiles, guard_middleware

    root = Path(ctx.ws.root).resolve()
    served = ServedFiles(lambda: ctx.ws.store, [Path(get_upload_folder()), Path(ctx.export_dir)])
    return {
        "head": library.SHORTCUTS_JS,
        "theme": gr.themes.Soft(),
        "css": CSS,
        "allowed_paths": [str(root / IMAGES_DIR), str(ctx.export_dir)],
        "blocked_paths": [str(root / f"{DB_NAME}{s}") for s in ("", "-wal", "-shm", "-journal")],
        "app_kwargs": {"middleware": [guard_middleware(served)]},
    }
