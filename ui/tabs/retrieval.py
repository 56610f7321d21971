"""Retrieval and prompt: why did this prompt lead to that action?"""

import json
from typing import Any

import gradio as gr

from dr_core.workbench import retrieval as wb
from ui.context import UIContext
from ui.errors import ui_handler

ABLATIONS = ["sa-icl", "cdl", "ddl", "bs"]


# -- handlers ------------------------------------------------------------------------------------
def load(ctx: UIContext, s: wb.RetrievalSession, task: str, seed: float, variation: Any, ablation: str):
    if not task:
        raise gr.Error("pick a task")
    s.ablation = ablation
    var = None if variation in (None, "", "random") else int(variation)
    image = wb.load_scene(ctx.ws, s, task, int(seed), var)
    return s, image, f"**{s.instruction}** (task `{s.task}`, seed {s.seed}, variation {s.variation})"


def plan(ctx: UIContext, s: wb.RetrievalSession):
    from dr_core.predictors import plan_source_label

    text = wb.run_planner(ctx.ws, s)
    label = plan_source_label(s.plan_source)
    if s.plan_source == "expert":
        return s, text, f"**{label}**: the expert's own labels for this episode (an oracle, not a planner)"
    return s, text, f"plan from the {label}"


def use_plan(ctx: UIContext, s: wb.RetrievalSession, text: str):
    wb.set_plan(s, text)
    return s, f"using your plan ({len(s.plan)} skills)"


def _ids(text: str) -> list[str]:
    return [t.strip() for t in (text or "").replace("\n", ",").split(",") if t.strip()]


def rank(ctx: UIContext, s: wb.RetrievalSession, plan_text: str, exclude: str, pin: str, ablation: str):
    if plan_text.strip() and plan_text.strip() != ", ".join(str(p) for p in s.plan):
        wb.set_plan(s, plan_text)
    s.exclude, s.pin, s.ablation = set(_ids(exclude)), _ids(pin), ablation
    rows, coverage = wb.retrieve(ctx.ws, s)
    return s, rows, coverage


def prompt(ctx: UIContext, s: wb.RetrievalSession):
    text, tokens, diff = wb.build_prompt_view(ctx.ws, s)
    return s, text, tokens, diff


def ask(ctx: UIContext, s: wb.RetrievalSession):
    reply, report, rows = wb.run_llm(ctx.ws, s)
    return s, reply, report, rows


def export(ctx: UIContext, s: wb.RetrievalSession) -> str:
    path = ctx.export_dir / f"trace-{s.task or 'none'}-{s.seed}.json"
    path.write_text(json.dumps(s.trace(), indent=1))
    return str(path)


# -- layout --------------------------------------------------------------------------------------
def build(ctx: UIContext) -> None:
    from dr_core.envs import task_names

    unseen = task_names("unseen")
    state = gr.State(wb.RetrievalSession())
    ctx.retrieval_state = state  # the robot tab can take the last reply's actions
    with gr.Row():
        task = gr.Dropdown(unseen + task_names("seen"), value=unseen[0] if unseen else None, label="task")
        seed = gr.Number(0, precision=0, label="seed")
        variation = gr.Dropdown(["random", "0", "1", "2", "3"], value="random", label="variation")
        ablation = gr.Dropdown(
            ABLATIONS,
            value="sa-icl",
            label="predictor configuration",
            info="sa-icl: the full method; cdl / ddl / bs: the paper's ablations",
        )
        load_b = gr.Button("Load scene", variant="primary", elem_id="ret-load")
    with gr.Row():
        scene = gr.Image(label="query scene", height=256, interactive=False)
        with gr.Column():
            title = gr.Markdown()
            plan_b = gr.Button("Run planner", elem_id="ret-plan")
            plan_text = gr.Textbox(label="S_hat (editable)", lines=3, elem_id="ret-plan-text")
            use_b = gr.Button("Use this plan", size="sm")
            plan_note = gr.Markdown()
    with gr.Row():
        exclude = gr.Textbox(label="exclude demo ids (comma-separated)")
        pin = gr.Textbox(label="pin demo ids (comma-separated)")
        rank_b = gr.Button("Retrieve", variant="primary", elem_id="ret-rank")
    ranking = gr.Dataframe(
        headers=wb.RANKING_COLUMNS,
        interactive=False,
        label="dual-library ranking",
        elem_id="ret-ranking",
        max_height=320,
    )
    coverage = gr.JSON(label="coverage view: plan tokens, gap, coverage picks, gap after")
    prompt_b = gr.Button("Build prompt", elem_id="ret-prompt")
    with gr.Row():
        prompt_text = gr.Code(
            label="prompt", language=None, lines=18, max_lines=30, elem_id="ret-prompt-text"
        )
        with gr.Column(scale=1):
            tokens = gr.Dataframe(
                headers=["section", "tokens"], interactive=False, label="tokens per section"
            )
    diff = gr.Code(label="diff against the previous run", language=None, lines=8)
    llm_b = gr.Button("Run LLM", variant="primary", elem_id="ret-llm")
    with gr.Row():
        reply = gr.Textbox(label="raw reply", lines=4, elem_id="ret-reply")
        report = gr.Textbox(label="parse report", lines=4)
    actions = gr.Dataframe(
        headers=["step", "predicted action", "decoded target", "expert action"],
        interactive=False,
        label="decoded actions vs the expert's for the same scene",
    )
    with gr.Row():
        export_b = gr.Button("Export trace (JSON)")
        export_f = gr.File(label="trace")

    load_b.click(
        ui_handler(lambda s, t, sd, v, a: load(ctx, s, t, sd, v, a)),
        [state, task, seed, variation, ablation],
        [state, scene, title],
        api_name="load_scene",
    )
    plan_b.click(
        ui_handler(lambda s: plan(ctx, s)), state, [state, plan_text, plan_note], api_name="run_planner"
    )
    use_b.click(ui_handler(lambda s, t: use_plan(ctx, s, t)), [state, plan_text], [state, plan_note])
    rank_b.click(
        ui_handler(lambda s, p, e, pn, a: rank(ctx, s, p, e, pn, a)),
        [state, plan_text, exclude, pin, ablation],
        [state, ranking, coverage],
        api_name="retrieve",
    )
    prompt_b.click(
        ui_handler(lambda s: prompt(ctx, s)),
        state,
        [state, prompt_text, tokens, diff],
        api_name="build_prompt",
    )
    llm_b.click(ui_handler(lambda s: ask(ctx, s)), state, [state, reply, report, actions], api_name="run_llm")
    export_b.click(ui_handler(lambda s: export(ctx, s)), state, export_f)
