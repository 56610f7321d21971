"""Retrieval and prompt: why did this prompt lead to that action?

The tab mirrors one :class:`~dr_core.workbench.retrieval.RetrievalSession`, whose stages (S_hat,
ranking, prompt, reply, what-if) each know what they were computed from. Every step returns the
whole derived view (:func:`view`), and any change of an input (task, seed, variation,
configuration, S_hat, the demo ids) marks again what no longer matches (:func:`marks`), so no
panel shows a result for another scene or plan without saying so. The slow steps show their
stage as they go, and Stop ends them.
"""

import dataclasses
import functools
import html
import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import gradio as gr

from dr_core.decompose.skills import format_plan
from dr_core.exceptions import DRError
from dr_core.methods import method_names
from dr_core.recompose.predictors import plan_source_label
from dr_core.workbench import retrieval as wb
from ui import heat_strip
from ui.context import UIContext
from ui.errors import error, info, ui_handler, warning

log = logging.getLogger("dr.ui")

# The ICL methods of the registry, from the full method down the paper's component table.
ABLATIONS = list(reversed(method_names("icl")))

# What every step writes (in this order after the session state): the notes, then the panels.
NOTES = ["state_note", "plan_note", "rank_status", "prompt_status", "llm_status", "wi_status"]
PANELS = [
    "ranking",
    "coverage",
    "prompt_text",
    "tokens",
    "diff",
    "reply",
    "report",
    "heat",
    "actions",
    "wi_summary",
    "wi_before",
    "wi_after",
    "wi_reply",
    "wi_report",
]
EDITOR = ["wi_drop", "wi_system", "wi_user"]  # filled from the prompt: written only when it changes
VIEW = NOTES + PANELS + EDITOR

# Each panel's stage and label (a stale panel's label says so).
PANEL_STAGES = {
    "ranking": ("ranking", "dual-library ranking"),
    "coverage": (
        "ranking",
        "coverage view: gap, coverage picks, gap after, gap tokens no demo holds, plan tokens",
    ),
    "prompt_text": ("prompt", "prompt"),
    "tokens": ("prompt", "tokens per section"),
    "diff": ("prompt", "diff against the previous run"),
    "reply": ("reply", "raw reply"),
    "report": ("reply", "parse report"),
    "actions": ("reply", "decoded actions vs the expert's for the same scene"),
    "wi_reply": ("whatif", "reply to the edited prompt"),
    "wi_report": ("whatif", "its parse report"),
}
STAGE_NOTES = {
    "ranking": "rank_status",
    "prompt": "prompt_status",
    "reply": "llm_status",
    "whatif": "wi_status",
}
STALE = " · STALE (see the note above)"


# -- the inputs ----------------------------------------------------------------------------------
def _ids(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in (text or "").replace("\n", ",").split(",") if t.strip())


def _variation(value: Any) -> int | None:
    return None if value in (None, "", "random") else int(value)


def selection(
    task: str, seed: Any, variation: Any, ablation: str, plan_text: str, exclude: str, pin: str
) -> wb.Selection:
    """The tab's inputs as the workbench reads them."""
    return wb.Selection(
        task=task or "",
        seed=int(seed or 0),
        variation=_variation(variation),
        ablation=ablation or "sa-icl",
        plan_text=plan_text or "",
        exclude=_ids(exclude),
        pin=_ids(pin),
    )


# -- the view ------------------------------------------------------------------------------------
def _md(text: object) -> str:
    return html.escape(str(text), quote=False).replace("[", "\\[").replace("]", "\\]").replace("_", "\\_")


def _stale_note(st: wb.StageStatus) -> str:
    return f"**Stale {wb.STAGE_LABELS[st.stage]}:** {_md(st.note)}."


def _plan_note(s: wb.RetrievalSession, st: wb.StageStatus) -> str:
    if st.stale:
        return _stale_note(st)
    if st.state != "current":
        return _md(st.note)
    if s.plan_source == "expert":
        return (
            f"**{plan_source_label('expert')}**: the expert's own labels for {_md(s.scene)} "
            "(an oracle, not a planner)"
        )
    if s.plan_source == "given":
        return f"using your plan ({len(s.plan)} skills) for {_md(s.scene)}"
    return f"plan from the {plan_source_label(s.plan_source)} for {_md(s.scene)}"


def _stage_note(s: wb.RetrievalSession, st: wb.StageStatus, message: str) -> str:
    if st.state == "failed":
        return (
            f"**Retrieve failed:** {_md(s.retrieve_error)}  \nNothing below builds on it: the "
            "ranking, prompt and reply are cleared until a Retrieve succeeds."
        )
    if message:
        return message
    return _stale_note(st) if st.stale else ""


def _whatif_summary(w: dict[str, Any] | None) -> str:
    if not w:
        return ""
    changed = w["changed"]
    if not changed:
        return "**Same action integers** as the unedited prompt's."
    items = ", ".join(f"action {a} {f}: {b} → {n}" for a, f, b, n in changed[:12])
    return f"**{len(changed)} integer(s) changed:** {items}" + (" …" if len(changed) > 12 else "")


def view(
    ctx: UIContext,
    s: wb.RetrievalSession,
    sel: wb.Selection,
    *,
    values: bool = True,
    messages: dict[str, str] | None = None,
) -> dict[str, Any]:
    """What the page shows of ``s`` against the inputs ``sel``: each stage's note, and each
    panel with its value (``values``; else its label only) and a stale mark where it no longer
    matches the inputs. ``messages``: a step's own word for a stage's note (refused, stopped)."""
    messages = messages or {}
    states = wb.status(ctx.ws, s, sel)
    scene = states["scene"]
    out: dict[str, Any] = {}
    if scene.stale:
        out["state_note"] = f"**Not loaded:** {_md(scene.note)}; every result below is for the loaded scene."
    elif s.cleared and scene.state == "current":
        out["state_note"] = f"Loaded {_md(s.scene)}: {_md(s.cleared)}."
    else:
        out["state_note"] = ""
    out["plan_note"] = messages.get("plan") or _plan_note(s, states["plan"])
    for stage, name in STAGE_NOTES.items():
        out[name] = _stage_note(s, states[stage], messages.get(stage, ""))

    def panel(name: str, value: Any) -> Any:
        stage, label = PANEL_STAGES[name]
        label += STALE if states[stage].stale else ""
        return gr.update(value=value, label=label) if values else gr.update(label=label)

    out["ranking"] = panel("ranking", s.ranking)
    out["coverage"] = panel("coverage", s.coverage)
    out["prompt_text"] = panel("prompt_text", s.prompt.text if s.prompt else "")
    out["tokens"] = panel("tokens", s.prompt_tokens)
    out["diff"] = panel("diff", s.prompt_diff)
    out["reply"] = panel("reply", s.reply)
    out["report"] = panel("report", s.report)
    out["actions"] = panel("actions", s.actions)
    out["wi_reply"] = panel("wi_reply", (s.whatif or {}).get("reply", ""))
    out["wi_report"] = panel("wi_report", (s.whatif or {}).get("report", ""))
    reply_note = states["reply"].note if states["reply"].stale else ""
    out["heat"] = heat_strip.render(s.strip, stale=reply_note)
    w = s.whatif
    wi_note = states["whatif"].note if states["whatif"].stale else ""
    out["wi_summary"] = _whatif_summary(w) if values else gr.update()
    out["wi_before"] = heat_strip.render(w["before"] if w else None, title="before the edit", stale=wi_note)
    out["wi_after"] = heat_strip.render(w["after"] if w else None, title="after the edit", stale=wi_note)
    for name in EDITOR:
        out[name] = gr.update()
    return out


def editor(s: wb.RetrievalSession) -> dict[str, Any]:
    """The what-if editor filled from the prompt (empty without one): its demo sections to
    drop, the system text and the user turn."""
    if s.prompt is None:
        return {"wi_drop": gr.update(choices=[], value=[]), "wi_system": "", "wi_user": ""}
    demos = [sec.name for sec in s.prompt.sections if sec.kind == "demo"]
    system, user = wb.whatif_text(s)
    return {"wi_drop": gr.update(choices=demos, value=[]), "wi_system": system, "wi_user": user}


def _ordered(out: dict[str, Any]) -> list[Any]:
    return [out[name] for name in VIEW]


# -- handlers ------------------------------------------------------------------------------------
POLL_S = 0.5  # how often a running step's status line is refreshed


class StepRun:
    """A workbench step run in a thread of its own, so the handler can stream its status line:
    iterate for the lines (``Run LLM (running) · asking … · 12 s``) while it runs; ``error`` is what it
    raised (None: it finished). Stop (:func:`dr_core.workbench.retrieval.stop`) ends it."""

    def __init__(self, s: wb.RetrievalSession, name: str, work: Callable[[], Any]):
        self.name, self.error = name, None
        self._stage = "starting"
        self._s, self._work = s, work
        self._thread = threading.Thread(target=self._run, name=f"retrieval: {name}", daemon=True)

    def _report(self, text: str) -> None:
        self._stage = text

    def _run(self) -> None:
        try:
            with wb.running(self._s, self.name, self._report):
                self._work()
        except BaseException as e:  # noqa: BLE001 - handed to the page by the handler
            self.error = e

    def __iter__(self) -> Iterator[str]:
        t0 = time.monotonic()
        self._thread.start()
        while self._thread.is_alive():
            job = self._s.job
            detail = job.detail() if job is not None else ""
            parts = [self._stage, detail, f"{time.monotonic() - t0:.0f} s"]
            yield f"**{_md(self.name)}** (running) · " + " · ".join(_md(p) for p in parts if p)
            self._thread.join(POLL_S)

    def outcome(self, stage: str) -> dict[str, str]:
        """The stage note's message for how the step ended (nothing when it succeeded); a
        failure is also a toast, and an unexpected error goes to the server log."""
        e = self.error
        if e is None:
            return {}
        if isinstance(e, wb.Cancelled):
            return {stage: f"**Stopped:** {_md(e)}"}
        if isinstance(e, DRError):
            warning(f"{self.name} failed: {e}")
            return {stage: f"**{_md(self.name)} failed:** {_md(e)}"}
        log.error("%s failed", self.name, exc_info=e)
        text = f"internal error in {self.name} ({type(e).__name__}: {e}); details are in the server log"
        warning(text)
        return {stage: f"**{_md(text)}**"}


def streamed(fn: Callable[..., Iterator[Any]]) -> Callable[..., Iterator[Any]]:
    """:func:`ui.errors.ui_handler` for a generator handler (Gradio streams what it yields)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Iterator[Any]:
        try:
            yield from fn(*args, **kwargs)
        except gr.Error:
            raise
        except DRError as e:
            raise error(e) from None
        except Exception as e:
            log.exception("handler %s failed", fn.__name__)
            raise error(
                f"internal error in {fn.__name__} ({type(e).__name__}: {e}); details are in the server log"
            ) from None

    return wrapper


def step(
    ctx: UIContext,
    s: wb.RetrievalSession,
    sel: wb.Selection,
    name: str,
    stage: str,
    work: Callable[[], Any],
) -> Iterator[tuple[bool, dict[str, Any]]]:
    """Run the workbench step ``work`` (the button ``name``, computing ``stage``): yield
    (False, the stage's status line) while it runs, then (True, the whole view). A refusal or
    failure (a DRError) is said in the stage's note and a toast."""
    note = STAGE_NOTES.get(stage, "plan_note")
    prompt = s.prompt
    run = StepRun(s, name, work)
    for line in run:
        yield False, {**{k: gr.update() for k in VIEW}, note: line}
    out = view(ctx, s, sel, messages=run.outcome(stage))
    if s.prompt is not prompt:
        out.update(editor(s))
    yield True, out


def load(ctx: UIContext, s: wb.RetrievalSession, sel: wb.Selection) -> Iterator[tuple[Any, ...]]:
    """Load scene: its status line while the scene builds, then the scene with every stage of
    the previous one cleared (the S_hat box too: a plan typed for the old scene is not this
    scene's)."""
    if not sel.task:
        raise gr.Error("pick a task")
    result: dict[str, Any] = {}

    def work() -> None:
        result["image"] = wb.load_scene(ctx.ws, s, sel.task, sel.seed, sel.variation)

    run = StepRun(s, "Load scene", work)
    for line in run:
        yield (
            s,
            gr.update(),
            gr.update(),
            gr.update(),
            *_ordered({**{k: gr.update() for k in VIEW}, "state_note": line}),
        )
    if run.error is not None:
        messages = run.outcome("scene")
        out = view(ctx, s, sel)
        out["state_note"] = messages.get("scene", "")
        yield (s, gr.update(), gr.update(), gr.update(), *_ordered(out))
        return
    s.ablation = sel.ablation
    title = f"**{s.instruction}** (task `{s.task}`, seed {s.seed}, variation {s.variation})"
    out = view(ctx, s, dataclasses.replace(sel, plan_text=""))
    out.update(editor(s))
    yield (s, result["image"], title, "", *_ordered(out))


def marks(ctx: UIContext, s: wb.RetrievalSession, sel: wb.Selection) -> list[Any]:
    """After an input changed: each stage's note and each panel's stale mark (no values)."""
    return _ordered(view(ctx, s, sel, values=False))


def stop(s: wb.RetrievalSession) -> str:
    text = wb.stop(s)
    info(text.replace("**", ""))
    return text


def whatif_drop(s: wb.RetrievalSession, drop: list[str]):
    return wb.whatif_text(s, drop or [])[1]


def export(ctx: UIContext, s: wb.RetrievalSession) -> str:
    path = ctx.export_dir / f"trace-{s.task or 'none'}-{s.seed}.json"
    path.write_text(json.dumps(s.trace(), indent=1))
    return str(path)


# -- layout --------------------------------------------------------------------------------------
def build(ctx: UIContext) -> None:
    from dr_core.envs import menu_task_names

    tasks = menu_task_names()
    state = gr.State(wb.RetrievalSession())
    ctx.retrieval_state = state  # the robot tab can take the last reply's actions
    c: dict[str, Any] = {}  # the view's components by name (VIEW)
    with gr.Row():
        task = gr.Dropdown(tasks, value=tasks[0] if tasks else None, label="task", elem_id="ret-task")
        seed = gr.Number(0, precision=0, label="seed", elem_id="ret-seed")
        variation = gr.Dropdown(
            ["random", "0", "1", "2", "3"], value="random", label="variation", elem_id="ret-variation"
        )
        ablation = gr.Dropdown(
            ABLATIONS,
            value="sa-icl",
            label="predictor configuration",
            info="sa-icl: the full method; cdl / ddl / bs: the paper's ablations",
            elem_id="ret-ablation",
        )
        load_b = gr.Button("Load scene", variant="primary", elem_id="ret-load")
    c["state_note"] = gr.Markdown(elem_id="ret-state")
    with gr.Row():
        scene = gr.Image(label="query scene", height=256, interactive=False, elem_id="ret-scene")
        with gr.Column():
            title = gr.Markdown(elem_id="ret-title")
            with gr.Row():
                plan_b = gr.Button("Run planner", elem_id="ret-plan", scale=3)
                plan_stop = gr.Button("Stop", variant="stop", size="sm", elem_id="ret-plan-stop", scale=1)
            plan_text = gr.Textbox(label="S_hat (editable)", lines=3, elem_id="ret-plan-text")
            use_b = gr.Button("Use this plan", size="sm")
            c["plan_note"] = gr.Markdown(elem_id="ret-plan-note", min_height=32)
    with gr.Row():
        exclude = gr.Textbox(label="exclude demo ids (comma-separated)", elem_id="ret-exclude")
        pin = gr.Textbox(label="pin demo ids (comma-separated)", elem_id="ret-pin")
        rank_b = gr.Button("Retrieve", variant="primary", elem_id="ret-rank")
        rank_stop = gr.Button("Stop", variant="stop", size="sm", elem_id="ret-rank-stop")
    c["rank_status"] = gr.Markdown(elem_id="ret-rank-status", min_height=32)
    c["ranking"] = gr.Dataframe(
        headers=wb.RANKING_COLUMNS,
        interactive=False,
        label=PANEL_STAGES["ranking"][1],
        elem_id="ret-ranking",
        max_height=320,
    )
    c["coverage"] = gr.JSON(label=PANEL_STAGES["coverage"][1], open=True, elem_id="ret-coverage")
    with gr.Row():
        prompt_b = gr.Button("Build prompt", elem_id="ret-prompt", scale=3)
        prompt_stop = gr.Button("Stop", variant="stop", size="sm", elem_id="ret-prompt-stop", scale=1)
    c["prompt_status"] = gr.Markdown(elem_id="ret-prompt-status", min_height=32)
    with gr.Row():
        c["prompt_text"] = gr.Code(
            label="prompt", language=None, lines=18, max_lines=30, elem_id="ret-prompt-text"
        )
        with gr.Column(scale=1):
            c["tokens"] = gr.Dataframe(
                headers=["section", "tokens"],
                interactive=False,
                label="tokens per section",
                elem_id="ret-tokens",
            )
    c["diff"] = gr.Code(label=PANEL_STAGES["diff"][1], language=None, lines=8, elem_id="ret-diff")
    with gr.Row():
        llm_b = gr.Button("Run LLM", variant="primary", elem_id="ret-llm", scale=3)
        llm_stop = gr.Button("Stop", variant="stop", size="sm", elem_id="ret-llm-stop", scale=1)
    c["llm_status"] = gr.Markdown(elem_id="ret-llm-status", min_height=32)
    with gr.Row():
        c["reply"] = gr.Textbox(label="raw reply", lines=4, elem_id="ret-reply")
        c["report"] = gr.Textbox(label="parse report", lines=4, elem_id="ret-report")
    c["heat"] = gr.HTML(heat_strip.render(None), label="token probabilities", elem_id="ret-heat")
    c["actions"] = gr.Dataframe(
        headers=["step", "predicted action", "decoded target", "expert action"],
        interactive=False,
        label=PANEL_STAGES["actions"][1],
        elem_id="ret-actions",
    )
    with gr.Accordion("What if: edit the prompt (drop a demo, change a label) and rerun", open=True):
        c["wi_drop"] = gr.CheckboxGroup([], label="drop demo sections", elem_id="ret-whatif-drop")
        c["wi_system"] = gr.Textbox(label="system text (editable)", lines=3, max_lines=8)
        c["wi_user"] = gr.Textbox(
            label="user turn: demos and query (editable)", lines=10, max_lines=24, elem_id="ret-whatif-user"
        )
        with gr.Row():
            wi_b = gr.Button("Rerun with the edited prompt", elem_id="ret-whatif-run", scale=3)
            wi_stop = gr.Button("Stop", variant="stop", size="sm", elem_id="ret-whatif-stop", scale=1)
        c["wi_status"] = gr.Markdown(elem_id="ret-whatif-status", min_height=32)
        c["wi_summary"] = gr.Markdown(elem_id="ret-whatif-summary")
        # Side by side, each strip scrolls inside its own box (min_width 0: a wide grid does
        # not widen its column past half the page).
        with gr.Row(equal_height=False):
            with gr.Column(min_width=0):
                c["wi_before"] = gr.HTML(
                    heat_strip.render(None, title="before the edit"), elem_id="ret-whatif-before"
                )
            with gr.Column(min_width=0):
                c["wi_after"] = gr.HTML(
                    heat_strip.render(None, title="after the edit"), elem_id="ret-whatif-after"
                )
        with gr.Row():
            c["wi_reply"] = gr.Textbox(
                label="reply to the edited prompt", lines=3, elem_id="ret-whatif-reply"
            )
            c["wi_report"] = gr.Textbox(label="its parse report", lines=3)
    with gr.Row():
        export_b = gr.Button("Export trace (JSON)")
        export_f = gr.File(label="trace")

    inputs = [task, seed, variation, ablation, plan_text, exclude, pin]
    ctx.retrieval_inputs = inputs  # the robot tab checks the reply it takes against them
    views = [c[name] for name in VIEW]

    def on_load(s, t, sd, v, a, p, e, pn):
        yield from load(ctx, s, selection(t, sd, v, a, p, e, pn))

    def on_plan(s, t, sd, v, a, p, e, pn):
        sel = selection(t, sd, v, a, p, e, pn)
        before = s.bases.get("plan")
        for done, out in step(ctx, s, sel, "Run planner", "plan", lambda: wb.run_planner(ctx.ws, s, sel)):
            # The box shows the new plan; after a failure it keeps what it held.
            text = format_plan(s.plan) if done and s.bases.get("plan") is not before else gr.update()
            yield (s, text, *_ordered(out))

    def on_use(s, t, sd, v, a, p, e, pn):
        sel = selection(t, sd, v, a, p, e, pn)
        for _, out in step(ctx, s, sel, "Use this plan", "plan", lambda: wb.use_plan(s, sel)):
            yield (s, gr.update(), *_ordered(out))

    def streaming(name: str, stage: str, work: Callable[[Any, wb.Selection, tuple[str, str]], Any]):
        """The handler of a step that writes the view: ``work(session, selection, (system, user))``
        (the what-if editor's texts, for the what-if)."""

        def handler(s, t, sd, v, a, p, e, pn, system="", user=""):
            sel = selection(t, sd, v, a, p, e, pn)
            for _, out in step(ctx, s, sel, name, stage, lambda: work(s, sel, (system, user))):
                yield (s, *_ordered(out))

        # Not the scripting API's names (Gradio names an event after its function).
        handler.__name__ = "page_" + name.lower().replace(" ", "_")
        return streamed(handler)

    def on_marks(s, t, sd, v, a, p, e, pn):
        return marks(ctx, s, selection(t, sd, v, a, p, e, pn))

    ev_load = load_b.click(
        streamed(on_load),
        [state, *inputs],
        [state, scene, title, plan_text, *views],
        api_visibility="private",
        show_progress_on=[scene],
        show_progress="minimal",
    )
    ev_plan = plan_b.click(
        streamed(on_plan),
        [state, *inputs],
        [state, plan_text, *views],
        api_visibility="private",
        show_progress_on=[c["plan_note"]],
        show_progress="minimal",
    )
    use_b.click(streamed(on_use), [state, *inputs], [state, plan_text, *views], api_visibility="private")
    ev_rank = rank_b.click(
        streaming("Retrieve", "ranking", lambda s, sel, _: wb.retrieve_for(ctx.ws, s, sel)),
        [state, *inputs],
        [state, *views],
        api_visibility="private",
        show_progress_on=[c["rank_status"]],
        show_progress="minimal",
    )
    ev_prompt = prompt_b.click(
        streaming("Build prompt", "prompt", lambda s, sel, _: wb.build_prompt_view(ctx.ws, s, sel=sel)),
        [state, *inputs],
        [state, *views],
        api_visibility="private",
        show_progress_on=[c["prompt_status"]],
        show_progress="minimal",
    )
    ev_llm = llm_b.click(
        streaming("Run LLM", "reply", lambda s, sel, _: wb.run_llm(ctx.ws, s, sel)),
        [state, *inputs],
        [state, *views],
        api_visibility="private",
        show_progress_on=[c["llm_status"]],
        show_progress="minimal",
    )
    ev_wi = wi_b.click(
        streaming("What if", "whatif", lambda s, sel, x: wb.run_whatif(ctx.ws, s, x[0], x[1], sel)),
        [state, *inputs, c["wi_system"], c["wi_user"]],
        [state, *views],
        api_visibility="private",
        show_progress_on=[c["wi_status"]],
        show_progress="minimal",
    )
    # Stop answers at once (no queue behind the running step), cancels the step's event and
    # its LLM request; each Stop speaks beside its own button.
    slow = [ev_load, ev_plan, ev_rank, ev_prompt, ev_llm, ev_wi]
    for button, note in (
        (plan_stop, "plan_note"),
        (rank_stop, "rank_status"),
        (prompt_stop, "prompt_status"),
        (llm_stop, "llm_status"),
        (wi_stop, "wi_status"),
    ):
        button.click(ui_handler(stop), state, c[note], cancels=slow, queue=False, api_visibility="private")
    for comp in inputs:
        comp.change(
            ui_handler(on_marks),
            [state, *inputs],
            views,
            queue=False,
            show_progress="hidden",
            api_visibility="private",
        )
    c["wi_drop"].input(ui_handler(whatif_drop), [state, c["wi_drop"]], c["wi_user"])
    _api(ctx, state, task, seed, variation, ablation, plan_text, exclude, pin, scene, title, c)
    export_b.click(ui_handler(lambda s: export(ctx, s)), state, export_f)


# -- the scripting API ----------------------------------------------------------------------------
def _api(
    ctx: UIContext, state: gr.State, task, seed, variation, ablation, plan_text, exclude, pin, scene, title, c
):
    """One endpoint per step for scripts (gradio_client): the session's own inputs, plain
    results, a refusal as an error. The page's events (streamed, the whole view) are private."""

    def load_scene(s, t, sd, v, a):
        if not t:
            raise gr.Error("pick a task")
        image = wb.load_scene(ctx.ws, s, t, int(sd or 0), _variation(v))
        s.ablation = a or "sa-icl"
        return s, image, f"**{s.instruction}** (task `{s.task}`, seed {s.seed}, variation {s.variation})"

    def run_planner(s):
        text = wb.run_planner(ctx.ws, s)
        return s, text, _plan_note(s, wb.status(ctx.ws, s)["plan"])

    def retrieve(s, p, e, pn, a):
        try:
            rows, coverage = wb.retrieve_edited(
                ctx.ws, s, p or "", list(_ids(e)), list(_ids(pn)), a or "sa-icl"
            )
        except DRError:
            return s, [], None  # kept in s.retrieve_error: the next steps refuse with it
        return s, rows, coverage

    def build_prompt(s):
        text, tokens, diff = wb.build_prompt_view(ctx.ws, s)
        return s, text, tokens, diff

    def run_llm(s):
        reply, report, rows = wb.run_llm(ctx.ws, s)
        return s, reply, report, rows

    def what_if(s, system, user):
        w = wb.run_whatif(ctx.ws, s, system, user)
        before = heat_strip.render(w["before"], title="before the edit")
        after = heat_strip.render(w["after"], title="after the edit")
        return s, w["reply"], w["report"], before, after, _whatif_summary(w)

    api = gr.Button(visible=False)
    api.click(
        ui_handler(load_scene),
        [state, task, seed, variation, ablation],
        [state, scene, title],
        api_name="load_scene",
    )
    api.click(ui_handler(run_planner), state, [state, plan_text, c["plan_note"]], api_name="run_planner")
    api.click(
        ui_handler(retrieve),
        [state, plan_text, exclude, pin, ablation],
        [state, c["ranking"], c["coverage"]],
        api_name="retrieve",
    )
    api.click(
        ui_handler(build_prompt),
        state,
        [state, c["prompt_text"], c["tokens"], c["diff"]],
        api_name="build_prompt",
    )
    api.click(ui_handler(run_llm), state, [state, c["reply"], c["report"], c["actions"]], api_name="run_llm")
    api.click(
        ui_handler(what_if),
        [state, c["wi_system"], c["wi_user"]],
        [state, c["wi_reply"], c["wi_report"], c["wi_before"], c["wi_after"], c["wi_summary"]],
        api_name="what_if",
    )
