"""A dashboard process for the security tests: the real file guard (ui.app.launch_kwargs), a
real Gradio server, and one edit endpoint that saves through the library store.

Run: python tests/security/_dashboard.py LIBRARY PORT  (prints READY when it serves), or
call :func:`launch` to serve from the calling process.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from types import SimpleNamespace

import gradio as gr

from dr_core.data.store import LibraryStore


def launch(library: str, port: int) -> tuple[gr.Blocks, LibraryStore]:
    """Serve ``library`` on 127.0.0.1:``port`` from this process (returns at once)."""
    from ui.app import launch_kwargs

    store = LibraryStore.open(library)
    ctx = SimpleNamespace(
        ws=SimpleNamespace(root=store.root, store=store), export_dir=Path(library).parent / "export"
    )
    ctx.export_dir.mkdir(exist_ok=True)
    demo_id = store.demo_ids()[0]
    image = str(store.get_demo(demo_id).keyframes[0].images["front"])

    def edit(source: str) -> str:
        version = store.mark_reviewed(demo_id, source=source)  # raises on a refused write
        return f"saved version {version}"

    with gr.Blocks() as app:
        src = gr.Textbox()
        out = gr.Textbox()
        gr.Button("edit").click(edit, src, out, api_name="edit")
        img = gr.Image()
        gr.Button("show").click(lambda: image, None, img, api_name="show")
    app.launch(
        server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True, **launch_kwargs(ctx)
    )
    return app, store


def main(library: str, port: int) -> None:
    launch(library, port)
    print("READY", flush=True)
    while True:
        time.sleep(3600)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
