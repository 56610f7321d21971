"""Evaluation: the runs of `dr eval`, their tables and figures, and any episode's trace.

Every handler that takes a folder from the page checks it here, on the server, against the
access policy (the library folder, ``--data-root`` folders and the runs folder of
``$DR_RUNS``): a client that calls the endpoints directly gets the same refusal as the page.
"""

from __future__ import annotations

import functools
import html
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gradio as gr

from dr_core.exceptions import DRError
from dr_core.workbench import evaluation as wb
from dr_core.workbench.retrieval import RANKING_COLUMNS
from dr_core.workbench.rollout import STEP_COLUMNS
from ui.access import AccessPolicy, policy_of
from ui.context import UIContext
from ui.errors import ui_handler


def _reported(fn: Callable[..., tuple[Any, ...]], n_out: int, what: str) -> Callable[..., tuple[Any, ...]]:
    """``fn`` whose last output is the status line: an error is shown there (after ``what``, the
    action) and in a toast, while the other outputs keep what they showed. (A raised error would
    put Gradio's red error badge over every output, hiding the chart and the run list.)"""
    handled = ui_handler(fn)

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> tuple[Any, ...]:
        try:
            return handled(*args, **kwargs)
        except gr.Error as e:
            gr.Warning(e.message)  # ui_handler has escaped it for the toast's HTML
            return (*(gr.skip() for _ in range(n_out - 1)), f"{what} not done: {html.unescape(e.message)}")

    return wrapper


def build(ctx: UIContext, app: gr.Blocks | None = None) -> None:
    library = ctx.ws.root
    default_root = wb.runs_root(library)

    def policy() -> AccessPolicy:
        # Read per call: the operator's policy is the context's, plus the runs folder it chose.
        return policy_of(ctx).with_roots(default_root)

    def runs_folder(r: str) -> Path:
        if not str(r or "").strip():
            raise DRError(f"the runs folder is empty; the default is {default_root}")
        return policy().check_path(r, "runs folder")

    def run_folder(r: str) -> Path:
        """A run folder the policy allows, with its run.db (a link there must stay inside too)."""
        p = policy()
        folder = p.check_path(r, "run folder")
        p.check_path(Path(str(r).strip()).expanduser() / "run.db", "run database")
        return folder

    def allowed_runs(root: Path) -> tuple[list[str], int]:
        runs, hidden = [], 0
        for r in wb.list_runs(root):
            try:
                run_folder(r)
                runs.append(r)
            except DRError:
                hidden += 1
        return runs, hidden

    def hint(root: Path, hidden: int = 0) -> str:
        text = wb.quick_run_hint(root, library) + "\n\n" + policy().folders_note()
        if hidden:
            text += f" {hidden} run folder(s) here link outside those folders and are not listed."
        return text

    root = gr.Textbox(
        str(default_root), label="runs folder (dr eval --out <folder>/<name>)", elem_id="eval-root"
    )
    with gr.Row():
        refresh = gr.Button("Refresh", size="sm", elem_id="eval-refresh")
        # value=None: Gradio would preselect the first run, and picking it then changes nothing,
        # so its table never showed.
        run = gr.Dropdown(allowed_runs(default_root)[0], value=None, label="run", scale=4, elem_id="eval-run")
        quick = gr.Button("Make a quick run", size="sm", elem_id="eval-quick")
    hint_md = gr.Markdown(hint(default_root), elem_id="eval-hint")
    status = gr.Textbox(label="status", interactive=False, elem_id="eval-status")
    table = gr.Markdown(elem_id="eval-table")
    bars = gr.Plot(label="success per task and method", elem_id="eval-bars")
    episodes = gr.Dataframe(
        headers=wb.EPISODE_COLUMNS,
        interactive=False,
        label="episodes (click one)",
        max_height=300,
        elem_id="eval-episodes",
    )
    gr.Markdown("#### Episode trace: the Retrieval and Rollout views of the first decision")
    plan = gr.Textbox(label="plan")
    ranking = gr.Dataframe(headers=RANKING_COLUMNS, interactive=False, label="retrieval")
    with gr.Row():
        prompt = gr.Code(label="prompt", language=None, lines=12, max_lines=20)
        reply = gr.Textbox(label="reply", lines=6)
    steps = gr.Dataframe(headers=STEP_COLUMNS, interactive=False, label="steps")
    trace = gr.JSON(label="whole trace")

    def _list(r, current=None):
        folder = runs_folder(r)
        runs, hidden = allowed_runs(folder)
        value = wb.canonical(current) if current else None
        value = value if value in runs else None
        return gr.Dropdown(runs, value=value), hint(folder, hidden), f"{len(runs)} run(s) in {folder}"

    refresh.click(
        _reported(_list, 3, "Refresh"), [root, run], [run, hint_md, status], api_name="eval_refresh"
    )
    if app is not None:  # a reloaded page lists the runs made since the server started
        app.load(_reported(_list, 3, "Refresh"), root, [run, hint_md, status])

    def _quick(r):
        folder = runs_folder(r)  # a folder to write into: the same rules as an import's
        run_folder(wb.quick_run_dir(folder))
        t0 = time.perf_counter()
        out = wb.make_quick_run(folder, library)
        runs, hidden = allowed_runs(folder)
        return (
            gr.Dropdown(runs, value=out),
            hint(folder, hidden),
            f"made the quick run in {out} ({time.perf_counter() - t0:.1f} s)",
        )

    quick.click(_reported(_quick, 3, "Quick run"), root, [run, hint_md, status], api_name="eval_quick_run")

    def _view(r):
        if not r:  # no run picked (yet): empty views
            return "", None, [], gr.skip()
        folder = run_folder(r)
        # The status line keeps what the action that picked this run said (a quick run's time).
        return (*wb.run_view(str(folder)), gr.skip())

    run.change(
        _reported(_view, 4, "Showing the run"), run, [table, bars, episodes, status], api_name="eval_run"
    )
    # A run picked by hand: the status line drops what an earlier action said.
    run.input(lambda r: f"showing {r}" if r else "", run, status, queue=False, show_progress="hidden")

    def _open(run_dir, rows, evt: gr.SelectData):
        if not run_dir:
            raise DRError("pick a run first; its episodes are listed here")
        folder = run_folder(run_dir)
        data = rows.values.tolist() if hasattr(rows, "values") else rows
        method, task, episode, seed = data[evt.index[0]][:4]
        t = wb.episode_trace(str(folder), method, task, int(episode), int(seed))
        return (*wb.trace_views(t), t, f"trace of {method} {task} episode {episode} seed {seed}")

    episodes.select(
        _reported(_open, 7, "Opening the episode"),
        [run, episodes],
        [plan, ranking, prompt, reply, steps, trace, status],
    )
