"""Library and labels: review and fix skill labels, with live validation and durable saves."""

from typing import Any

import gradio as gr

from dr_core.workbench import labels as wb
from ui.context import UIContext
from ui.errors import ui_handler

ANY = "(any)"


def _opt(v: str | None) -> str | None:
    return None if v in (None, "", ANY) else v


# -- handlers (plain functions: unit-tested without a browser) ---------------------------------
def episodes(
    ctx: UIContext, task: str, split: str, skill: str, status: str, flagged_only: bool
) -> list[list[Any]]:
    filt = wb.EpisodeFilter(
        task=_opt(task),
        split=_opt(split),
        skill=_opt(skill),
        status=_opt(status),
        flagged=True if flagged_only else None,
    )
    return wb.episode_rows(ctx.ws, filt)


def open_demo(ctx: UIContext, demo_id: str) -> tuple[dict[str, Any], list[tuple[str, str]], str, int]:
    """(selection state, filmstrip items, header markdown, number of keyframes - 1)."""
    if not demo_id:
        raise gr.Error("pick a demo in the episode list first")
    view = wb.demo_view(ctx.ws, demo_id)
    items = [
        (f.image, "0: o_0 (start)" if f.index == 0 else f"{f.index}: {f.label or '(unlabelled)'}  {f.action}")
        for f in view.frames
        if f.image
    ]
    header = (
        f"**{view.demo_id}** · task `{view.task}` · version {view.version}"
        f"{' · FLAGGED' if view.flagged else ''}\n\n> {view.instruction}\n\n"
        f"movable: {', '.join(view.movable) or '(none)'} · scene objects: {', '.join(view.scene_objects)}"
    )
    kmax = len(view.frames) - 1
    state = {"demo_id": view.demo_id, "version": view.version, "k": min(1, kmax), "kmax": kmax}
    return state, items, header, kmax


def step_keyframe(state: dict[str, Any], k: Any, step: int) -> int:
    """Keyframe k + step, kept within the open demo's 0..K (the slider rejects anything else,
    and every panel reading it would then show an error)."""
    if not state:
        return 0
    kmax = int(state.get("kmax", 0))
    return int(max(0, min(kmax, int(k or 0) + step)))


def filtered(ctx: UIContext, current: str | None, *filters: Any) -> tuple[list[list[Any]], Any]:
    """(episode rows, the demo dropdown): the dropdown offers the rows' demos, and a demo the
    filter hides is replaced by the first one shown (nothing matches: the open demo stays)."""
    rows = episodes(ctx, *filters)
    ids = [r[0] for r in rows]
    if not ids:
        return rows, gr.Dropdown()
    return rows, gr.Dropdown(choices=ids, value=current if current in ids else ids[0])


def keyframe(ctx: UIContext, state: dict[str, Any], k: int) -> tuple[str | None, str, str, str]:
    """(image, label text, action + gripper text, validation message) of keyframe k."""
    if not state:
        return None, "", "", ""
    view = wb.demo_view(ctx.ws, state["demo_id"])
    k = int(max(0, min(k, len(view.frames) - 1)))
    state["k"] = k
    f = view.frames[k]
    info = f"keyframe {k} (dense frame {f.frame}) · action {f.action} · gripper {f.gripper}"
    if k == 0:
        return f.image, "", info, "o_0 is the start of the demo; labels belong to segments 1..K"
    info += f" · label source: {f.source or '-'}"
    msg = wb.check_label(ctx.ws, state["demo_id"], k - 1, f.label).message if f.label else "unlabelled"
    return f.image, f.label, info, msg


def camera_views(
    ctx: UIContext, state: dict[str, Any], k: int, camera: str = "front"
) -> tuple[str | None, list[tuple[str, str]]]:
    """(image of ``camera`` at keyframe k, every camera's image of keyframe k as gallery items)."""
    if not state:
        return None, []
    view = wb.demo_view(ctx.ws, state["demo_id"])
    f = view.frames[int(max(0, min(k, len(view.frames) - 1)))]
    views = dict(f.views)
    return views.get(camera) or f.image, [(path, cam) for cam, path in f.views]


def check(ctx: UIContext, state: dict[str, Any], text: str) -> str:
    if not state or state.get("k", 0) == 0:
        return "select a segment (keyframe 1..K) to edit its label"
    if not text.strip():
        return "type a label such as Grasp[red_block] or Place[red_block, plate]"
    return wb.check_label(ctx.ws, state["demo_id"], state["k"] - 1, text).message


def save(ctx: UIContext, state: dict[str, Any], text: str, user: str = "human") -> tuple[dict[str, Any], str]:
    if not state or state.get("k", 0) == 0:
        raise gr.Error("select a segment (keyframe 1..K) to save its label")
    try:
        version = wb.save_label(ctx.ws, state["demo_id"], state["k"] - 1, text, state["version"], user=user)
    except Exception as e:
        if type(e).__name__ == "LabelConflictError":
            raise gr.Error(
                f"{e} Reload the demo to see their change, then edit again.", print_exception=False
            ) from None
        raise
    return {**state, "version": version}, f"saved segment {state['k']}: {text.strip()} (version {version})"


def undo(ctx: UIContext, state: dict[str, Any]) -> tuple[dict[str, Any], str]:
    msg = wb.undo(ctx.ws, state["demo_id"], state["version"])
    return {**state, "version": ctx.ws.store.demo_version(state["demo_id"])}, msg


def redo(ctx: UIContext, state: dict[str, Any]) -> tuple[dict[str, Any], str]:
    msg = wb.redo(ctx.ws, state["demo_id"], state["version"])
    return {**state, "version": ctx.ws.store.demo_version(state["demo_id"])}, msg


def reviewed(ctx: UIContext, state: dict[str, Any]) -> tuple[dict[str, Any], str]:
    if not state:
        raise gr.Error("pick a demo first")
    version = wb.mark_reviewed(ctx.ws, state["demo_id"], state["version"])
    return {**state, "version": version}, "labels marked as reviewed"


def flag(ctx: UIContext, state: dict[str, Any], flagged: bool, note: str) -> tuple[dict[str, Any], str]:
    version = wb.set_flag(ctx.ws, state["demo_id"], flagged, note, state["version"])
    return {**state, "version": version}, ("flagged for review" if flagged else "flag cleared")


def export(ctx: UIContext) -> str:
    path = ctx.export_dir / "labels.json"
    wb.export_labels(ctx.ws, path)
    return str(path)


def neighbour(ctx: UIContext, rows: Any, demo_id: str, step: int) -> str:
    ids = [r[0] for r in _rows(rows)]
    if not ids:
        return demo_id
    i = ids.index(demo_id) if demo_id in ids else -1
    return ids[max(0, min(len(ids) - 1, i + step))]


def _rows(rows: Any) -> list[list[Any]]:
    if hasattr(rows, "values"):  # a pandas DataFrame from gr.Dataframe
        return rows.values.tolist()
    return list(rows or [])


# -- layout --------------------------------------------------------------------------------------
def build(ctx: UIContext, app: gr.Blocks) -> None:
    ws = ctx.ws
    tasks = sorted({d.task for d in ws.demos()})
    verbs = [v.name for v in ws.store.vocabulary]
    state = gr.State({})
    with gr.Row():
        f_task = gr.Dropdown([ANY, *tasks], value=ANY, label="task", elem_id="f-task")
        f_split = gr.Dropdown([ANY, "seen", "unseen"], value=ANY, label="split")
        f_skill = gr.Dropdown([ANY, *verbs], value=ANY, label="skill")
        f_status = gr.Dropdown([ANY, *wb.STATUSES], value=ANY, label="label status")
        f_flag = gr.Checkbox(label="flagged only")
    table = gr.Dataframe(
        headers=wb.EPISODE_COLUMNS,
        value=episodes(ctx, ANY, ANY, ANY, ANY, False),
        interactive=False,
        max_height=260,
        label="episodes",
        elem_id="episodes",
    )
    with gr.Row():
        ids = [d.id for d in ws.demos()]
        demo_id = gr.Dropdown(ids, value=ids[0] if ids else None, label="demo", elem_id="demo-id", scale=3)
        prev_ep = gr.Button("◀ episode (p)", elem_id="ep-prev", size="sm")
        next_ep = gr.Button("episode ▶ (n)", elem_id="ep-next", size="sm")
    header = gr.Markdown(elem_id="demo-header")
    # Whole frames (contain, not cover), one column width each even for a one-frame strip; one
    # row of 8 shows at once (longer demos scroll inside the strip).
    strip = gr.Gallery(
        label="keyframes",
        columns=8,
        height=200,
        object_fit="contain",
        fit_columns=False,
        allow_preview=False,
        elem_id="filmstrip",
    )
    with gr.Row():
        with gr.Column(scale=2):
            image = gr.Image(label="keyframe", height=300, interactive=False, elem_id="kf-image")
            camera = gr.Radio(list(wb.CAMERA_ORDER), value="front", label="camera", elem_id="kf-camera")
        with gr.Column(scale=3):
            with gr.Row():
                prev_kf = gr.Button("◀ keyframe (←)", elem_id="kf-prev", size="sm")
                scrub = gr.Slider(0, 1, value=1, step=1, label="keyframe", elem_id="kf-slider")
                next_kf = gr.Button("keyframe ▶ (→)", elem_id="kf-next", size="sm")
            info = gr.Markdown()
            label = gr.Textbox(label="skill label", placeholder="Grasp[red_block]", elem_id="label-edit")
            verdict = gr.Markdown(elem_id="label-verdict")
            with gr.Row():
                save_b = gr.Button("Save", variant="primary", elem_id="label-save")
                undo_b = gr.Button("Undo", elem_id="label-undo")
                redo_b = gr.Button("Redo", elem_id="label-redo")
                review_b = gr.Button("Mark reviewed", elem_id="label-reviewed")
            status = gr.Markdown(elem_id="label-status")
            with gr.Row():
                flag_c = gr.Checkbox(label="flag this demo")
                flag_note = gr.Textbox(label="flag note", scale=3)
                flag_b = gr.Button("Set flag", size="sm")
    views = gr.Gallery(
        label="all cameras at this keyframe",
        columns=5,
        height=280,
        object_fit="contain",
        fit_columns=False,
        allow_preview=False,
        elem_id="kf-views",
    )
    with gr.Row():
        export_b = gr.Button("Export labels (JSON)")
        export_f = gr.File(label="labels.json")
    with gr.Row():
        freq = gr.Plot(value=wb.skill_frequency_figure(ws.demos()), label="skill frequency")
        cov = gr.Plot(value=wb.coverage_figure(ws.demos()), label="label coverage")

    filters = [f_task, f_split, f_skill, f_status, f_flag]
    for f in filters:
        f.change(ui_handler(lambda d, *a: filtered(ctx, d, *a)), [demo_id, *filters], [table, demo_id])

    def _open(did: str):
        st, items, head, kmax = open_demo(ctx, did)
        img, lab, inf, msg = keyframe(ctx, st, st["k"])
        return st, items, head, gr.Slider(0, max(kmax, 1), value=st["k"], step=1), img, lab, inf, msg

    opened = [state, strip, header, scrub, image, label, info, verdict]
    demo_id.change(ui_handler(_open), demo_id, opened, api_name="open_demo")
    app.load(
        ui_handler(
            lambda d: _open(d) if d else ({}, [], "the library is empty", gr.Slider(0, 1), None, "", "", "")
        ),
        demo_id,
        opened,
    )

    def _pick(rows, evt: gr.SelectData):
        return _rows(rows)[evt.index[0]][0]

    table.select(ui_handler(_pick), table, demo_id)
    prev_ep.click(ui_handler(lambda rows, d: neighbour(ctx, rows, d, -1)), [table, demo_id], demo_id)
    next_ep.click(ui_handler(lambda rows, d: neighbour(ctx, rows, d, +1)), [table, demo_id], demo_id)
    scrub.change(
        ui_handler(lambda st, k: keyframe(ctx, st, k)),
        [state, scrub],
        [image, label, info, verdict],
        api_name="keyframe",
    )
    # The chosen camera's view replaces the front image; the gallery shows all five.
    scrub.change(
        ui_handler(lambda st, k, cam: camera_views(ctx, st, k, cam)), [state, scrub, camera], [image, views]
    )
    camera.change(
        ui_handler(lambda st, k, cam: camera_views(ctx, st, k, cam)), [state, scrub, camera], [image, views]
    )
    prev_kf.click(lambda k, st: step_keyframe(st, k, -1), [scrub, state], scrub)
    next_kf.click(lambda k, st: step_keyframe(st, k, +1), [scrub, state], scrub)
    label.input(ui_handler(lambda st, t: check(ctx, st, t)), [state, label], verdict, api_name="check_label")

    def _after_change(st):
        _, items, head, _ = open_demo(ctx, st["demo_id"])
        return items, head, wb.skill_frequency_figure(ctx.ws.demos()), wb.coverage_figure(ctx.ws.demos())

    refresh = [strip, header, freq, cov]
    save_b.click(
        ui_handler(lambda st, t: save(ctx, st, t)), [state, label], [state, status], api_name="save_label"
    ).success(ui_handler(_after_change), state, refresh)
    undo_b.click(ui_handler(lambda st: undo(ctx, st)), state, [state, status]).success(
        ui_handler(_after_change), state, refresh
    ).success(ui_handler(lambda st: keyframe(ctx, st, st["k"])[1]), state, label)
    redo_b.click(ui_handler(lambda st: redo(ctx, st)), state, [state, status]).success(
        ui_handler(_after_change), state, refresh
    ).success(ui_handler(lambda st: keyframe(ctx, st, st["k"])[1]), state, label)
    review_b.click(ui_handler(lambda st: reviewed(ctx, st)), state, [state, status]).success(
        ui_handler(_after_change), state, refresh
    )
    flag_b.click(
        ui_handler(lambda st, f, n: flag(ctx, st, f, n)), [state, flag_c, flag_note], [state, status]
    ).success(ui_handler(_after_change), state, refresh)
    export_b.click(ui_handler(lambda: export(ctx)), None, export_f)


# Keyboard shortcuts: arrows step through keyframes, n / p through episodes (not while typing).
SHORTCUTS_JS = """
<script>
document.addEventListener('keydown', (e) => {
  const t = e.target;
  if (t && (t.tagName === 'INPUT' || t.tagName === 'TEXTAREA' || t.isContentEditable)) return;
  const ids = {ArrowRight: 'kf-next', ArrowLeft: 'kf-prev', n: 'ep-next', p: 'ep-prev'};
  const id = ids[e.key]; if (!id) return;
  const b = document.getElementById(id); if (b) { b.click(); e.preventDefault(); }
});
</script>
"""
