"""Evaluation: the runs of `dr eval`, their tables and figures, and any episode's trace."""

from pathlib import Path

import gradio as gr

from dr_core.workbench import evaluation as wb
from dr_core.workbench.retrieval import RANKING_COLUMNS
from dr_core.workbench.rollout import STEP_COLUMNS
from ui.access import policy_of
from ui.context import UIContext
from ui.errors import ui_handler


def build(ctx: UIContext, app: gr.Blocks | None = None) -> None:
    root = gr.Textbox(str(wb.runs_root()), label="runs folder (dr eval --out <folder>/<name>)")
    library = ctx.ws.root
    with gr.Row():
        refresh = gr.Button("Refresh", size="sm")
        # value=None: Gradio would preselect the first run, and picking it then changes nothing,
        # so its table never showed (the screenshot script waited for it in vain).
        run = gr.Dropdown(wb.list_runs(wb.runs_root()), value=None, label="run", scale=4, elem_id="eval-run")
        quick = gr.Button("Make a quick run", size="sm", elem_id="eval-quick")
    hint = gr.Markdown(wb.quick_run_hint(wb.runs_root(), library), elem_id="eval-hint")
    table = gr.Markdown(elem_id="eval-table")
    bars = gr.Plot(label="success per task and method")
    episodes = gr.Dataframe(
        headers=wb.EPISODE_COLUMNS, interactive=False, label="episodes (click one)", max_height=300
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
        runs = wb.list_runs(r)
        return gr.Dropdown(runs, value=current if current in runs else None), wb.quick_run_hint(r, library)

    refresh.click(ui_handler(_list), [root, run], [run, hint])
    if app is not None:  # a reloaded page lists the runs made since the server started
        app.load(ui_handler(_list), root, [run, hint])

    def _quick(r):
        # The server's own runs folder is the operator's choice; another one typed here is a
        # folder to write into, which without a login must lie under a data root.
        if Path(r).expanduser().resolve() != wb.runs_root().resolve():
            policy_of(ctx).check_path(r, "runs folder")
        out = wb.make_quick_run(r, library)
        return gr.Dropdown(wb.list_runs(r), value=out), wb.quick_run_hint(r, library)

    quick.click(ui_handler(_quick), root, [run, hint], api_name="eval_quick_run")

    def _view(r):
        return wb.run_view(r) if r else ("", None, [])  # no run picked (yet): empty views

    run.change(ui_handler(_view), run, [table, bars, episodes], api_name="eval_run")

    def _open(run_dir, rows, evt: gr.SelectData):
        data = rows.values.tolist() if hasattr(rows, "values") else rows
        method, task, episode, seed = data[evt.index[0]][:4]
        t = wb.episode_trace(run_dir, method, task, int(episode), int(seed))
        return (*wb.trace_views(t), t)

    episodes.select(ui_handler(_open), [run, episodes], [plan, ranking, prompt, reply, steps, trace])
