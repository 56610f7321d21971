"""Retrieval and prompt: why did this prompt lead to that action?"""

import json
from typing import Any

import gradio as gr

from dr_core.exceptions import DRError
from dr_core.methods import method_names
from dr_core.workbench import retrieval as wb
from ui import heat_strip
from ui.context import UIContext
from ui.errors import ui_handler, warning

# The ICL methods of the registry, from the full method down the paper's component table.
ABLATIONS = list(reversed(method_names("icl")))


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
    try:
        rows, coverage = wb.retrieve_edited(ctx.ws, s, plan_text, _ids(exclude), _ids(pin), ablation)
    except DRError:
        # Not raised: the session must come back with the error kept and the stale state
        # cleared (Gradio keeps a handler's state changes only from its return value).
        return s, [], None
    return s, rows, coverage


def after_rank(s: wb.RetrievalSession):
    """After Retrieve: on failure say so beside the button (and in a toast) and clear what
    the failed edit made stale (the ranking, the prompt, the reply and its strip)."""
    if not s.retrieve_error:
        return ("", *[gr.update()] * 6)
    warning(f"Retrieve failed: {s.retrieve_error}")
    msg = (
        f"**Retrieve failed:** {_md_escape(s.retrieve_error)}  \nNothing below uses this edit: the "
        "ranking, prompt and reply are cleared until a Retrieve succeeds."
    )
    return msg, [], None, "", "", "", heat_strip.render(None)


def _md_escape(text: str) -> str:
    import html

    return html.escape(text, quote=False).replace("[", "\\[").replace("]", "\\]").replace("_", "\\_")


def prompt(ctx: UIContext, s: wb.RetrievalSession):
    text, tokens, diff = wb.build_prompt_view(ctx.ws, s)
    return s, text, tokens, diff


def ask(ctx: UIContext, s: wb.RetrievalSession):
    reply, report, rows = wb.run_llm(ctx.ws, s)
    return s, reply, report, rows


def show_strip(s: wb.RetrievalSession) -> str:
    return heat_strip.render(s.strip)


def whatif_start(s: wb.RetrievalSession):
    """Fill the what-if editor from the prompt just built (demo sections to drop, the texts)."""
    if s.prompt is None:
        return gr.update(), gr.update(), gr.update()
    demos = [sec.name for sec in s.prompt.sections if sec.kind == "demo"]
    system, user = wb.whatif_text(s)
    return gr.update(choices=demos, value=[]), system, user


def whatif_drop(s: wb.RetrievalSession, drop: list[str]):
    return wb.whatif_text(s, drop or [])[1]


def whatif_run(ctx: UIContext, s: wb.RetrievalSession, system: str, user: str):
    w = wb.run_whatif(ctx.ws, s, system, user)
    changed = w["changed"]
    if not changed:
        summary = "**Same action integers** as before the edit."
    else:
        items = ", ".join(f"action {a} {f}: {b} → {n}" for a, f, b, n in changed[:12])
        summary = f"**{len(changed)} integer(s) changed:** {items}" + (" …" if len(changed) > 12 else "")
    return (
        s,
        w["reply"],
        w["report"],
        heat_strip.render(w["before"], title="before the edit"),
        heat_strip.render(w["after"], title="after the edit"),
        summary,
    )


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
    rank_status = gr.Markdown(elem_id="ret-rank-status")
    ranking = gr.Dataframe(
        headers=wb.RANKING_COLUMNS,
        interactive=False,
        label="dual-library ranking",
        elem_id="ret-ranking",
        max_height=320,
    )
    coverage = gr.JSON(
        label="coverage view: plan tokens, gap, coverage picks, gap after, gap tokens no demo holds",
        elem_id="ret-coverage",
    )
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
    heat = gr.HTML(heat_strip.render(None), label="token probabilities", elem_id="ret-heat")
    actions = gr.Dataframe(
        headers=["step", "predicted action", "decoded target", "expert action"],
        interactive=False,
        label="decoded actions vs the expert's for the same scene",
    )
    with gr.Accordion("What if: edit the prompt (drop a demo, change a label) and rerun", open=True):
        wi_drop = gr.CheckboxGroup([], label="drop demo sections", elem_id="ret-whatif-drop")
        wi_system = gr.Textbox(label="system text (editable)", lines=3, max_lines=8)
        wi_user = gr.Textbox(
            label="user turn: demos and query (editable)", lines=10, max_lines=24, elem_id="ret-whatif-user"
        )
        wi_b = gr.Button("Rerun with the edited prompt", elem_id="ret-whatif-run")
        wi_summary = gr.Markdown(elem_id="ret-whatif-summary")
        with gr.Row():
            wi_before = gr.HTML(heat_strip.render(None, title="before the edit"), elem_id="ret-whatif-before")
            wi_after = gr.HTML(heat_strip.render(None, title="after the edit"), elem_id="ret-whatif-after")
        with gr.Row():
            wi_reply = gr.Textbox(label="reply to the edited prompt", lines=3)
            wi_report = gr.Textbox(label="its parse report", lines=3)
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
    ).then(after_rank, state, [rank_status, ranking, coverage, prompt_text, diff, reply, heat])
    prompt_b.click(
        ui_handler(lambda s: prompt(ctx, s)),
        state,
        [state, prompt_text, tokens, diff],
        api_name="build_prompt",
    ).then(ui_handler(whatif_start), state, [wi_drop, wi_system, wi_user])
    llm_b.click(
        ui_handler(lambda s: ask(ctx, s)), state, [state, reply, report, actions], api_name="run_llm"
    ).then(show_strip, state, heat)
    wi_drop.input(ui_handler(whatif_drop), [state, wi_drop], wi_user)
    wi_b.click(
        ui_handler(lambda s, sy, u: whatif_run(ctx, s, sy, u)),
        [state, wi_system, wi_user],
        [state, wi_reply, wi_report, wi_before, wi_after, wi_summary],
        api_name="what_if",
    )
    export_b.click(ui_handler(lambda s: export(ctx, s)), state, export_f)
