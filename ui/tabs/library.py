"""Library and labels: review and fix skill labels, with live validation and durable saves.

The tab's state model: every panel is a function of the store and of what the session has
selected (the filters, the open demo, its keyframe k, the camera). Each line is one handler
in build():

  filters ──► episodes table, demo list (a demo the filter hides gives way to the first shown)
  demo (picked, or the first one on page load) ──► demo panels: header (version, label status,
       flag and note), filmstrip, keyframe range, flag box and note, object positions at o_0;
       and the keyframe panels
  page load ──► also the episodes table and the charts (the store may have changed since start)
  k ──► keyframe panels: image of the chosen camera, all cameras, label, label source, verdict
  camera ──► image, all cameras
  label text as typed ──► verdict
  every write (save, undo, redo, mark reviewed, set flag, save positions) ──► status line, then the demo
       panels, keyframe panels, episodes table and charts, all read again from the store
       (after_write)

The selection is one :class:`Selection` per session (in a gr.State); handlers update it in
place, so a refresh that finishes after a newer one began (another write, another demo or
keyframe opened) sees that and leaves those panels to the newer handler instead of showing
what it read before. Writes pass the version the selection last read, so a change someone
else made first is refused, never overwritten."""

from dataclasses import dataclass
from typing import Any

import gradio as gr

from dr_core.workbench import labels as wb
from dr_core.workbench import positions as wb_positions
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


@dataclass
class Selection:
    """What one session has open. Mutable: every handler updates the session's one instance."""

    demo_id: str = ""
    version: int = 0  # the demo's version as last read; writes pass it (a stale one is refused)
    k: int = 0  # the keyframe shown (segment k is the motion from keyframe k-1 to k)
    kmax: int = 0
    writes: int = 0  # this session's writes so far: a refresh older than the newest is dropped


def _strip(view: wb.DemoView) -> list[tuple[str, str]]:
    return [
        (f.image, "0: o_0 (start)" if f.index == 0 else f"{f.index}: {f.label or '(unlabelled)'}  {f.action}")
        for f in view.frames
        if f.image
    ]


def _header(view: wb.DemoView) -> str:
    flag = f" · FLAGGED{f': {view.flag_note}' if view.flag_note else ''}" if view.flagged else ""
    return (
        f"**{view.demo_id}** · task `{view.task}` · version {view.version} · labels {view.status}{flag}"
        f"\n\n> {view.instruction}\n\n"
        f"movable: {', '.join(view.movable) or '(none)'} · scene objects: "
        f"{', '.join(view.scene_objects) or '(no object positions recorded)'}"
    )


def _demo_panels(view: wb.DemoView, k: int) -> tuple[Any, ...]:
    """(filmstrip, header, keyframe slider, flag box, flag note, object positions) of a demo,
    the slider at k."""
    scrub = gr.Slider(0, max(len(view.frames) - 1, 1), value=k, step=1)
    return _strip(view), _header(view), scrub, view.flagged, view.flag_note, view.positions


def _keyframe_panels(ctx: UIContext, view: wb.DemoView, k: int, camera: str) -> tuple[Any, ...]:
    """(image of ``camera``, all cameras, label, info line with the label source, verdict) at k."""
    f = view.frames[k]
    image, gallery = _cameras(f, camera)
    info = f"keyframe {k} (dense frame {f.frame}) · action {f.action} · gripper {f.gripper}"
    if k == 0:
        return image, gallery, "", info, "o_0 is the start of the demo; labels belong to segments 1..K"
    info += f" · label source: {f.source or '-'}"
    if wb.is_proposal(f.source) and view.status != "reviewed":
        info += " · **proposed**: check it, then Save an edit or Accept all"
    msg = wb.check_label(ctx.ws, view.demo_id, k - 1, f.label).message if f.label else "unlabelled"
    return image, gallery, f.label, info, msg


def _cameras(f: wb.FrameView, camera: str) -> tuple[str | None, list[tuple[str, str]]]:
    """(the image of ``camera``, or the front one, and every camera as gallery items)."""
    return dict(f.views).get(camera) or f.image, [(path, cam) for cam, path in f.views]


def _clamp(view: wb.DemoView, k: Any) -> int:
    return int(max(0, min(int(k or 0), len(view.frames) - 1)))


def open_all(ctx: UIContext, sel: Selection, demo_id: str | None, camera: str = "front") -> tuple[Any, ...]:
    """Open ``demo_id`` at segment 1: the demo panels, then the keyframe panels."""
    if not demo_id:
        sel.demo_id, sel.version, sel.k, sel.kmax = "", 0, 0, 0
        empty = gr.Slider(0, 1, value=0, step=1)
        return [], "the library is empty", empty, False, "", "", None, [], "", "", ""
    view = wb.demo_view(ctx.ws, demo_id)
    sel.demo_id, sel.version = view.demo_id, view.version
    sel.kmax = len(view.frames) - 1
    sel.k = min(1, sel.kmax)
    return (*_demo_panels(view, sel.k), *_keyframe_panels(ctx, view, sel.k, camera))


def keyframe_panels(ctx: UIContext, sel: Selection, k: Any, camera: str = "front") -> tuple[Any, ...]:
    """The keyframe panels at keyframe k of the open demo (k becomes the selected one)."""
    if not sel.demo_id:
        return None, [], "", "", ""
    view = wb.demo_view(ctx.ws, sel.demo_id)
    sel.k = _clamp(view, k)
    return _keyframe_panels(ctx, view, sel.k, camera)


def camera_views(
    ctx: UIContext, sel: Selection, k: int, camera: str = "front"
) -> tuple[str | None, list[tuple[str, str]]]:
    """(image of ``camera`` at keyframe k, every camera's image of keyframe k as gallery items)."""
    if not sel.demo_id:
        return None, []
    view = wb.demo_view(ctx.ws, sel.demo_id)
    return _cameras(view.frames[_clamp(view, k)], camera)


def after_write(ctx: UIContext, sel: Selection, camera: str, *filters: Any) -> tuple[Any, ...]:
    """Everything a write changes, read again from the store: the demo panels (at the same k),
    the keyframe panels, the episodes table and the two charts.

    What the session opened or wrote meanwhile wins: after a newer write nothing is shown (its
    own refresh follows), after another demo opened its panels are left alone, and after a
    keyframe step the keyframe panels are."""
    demo_id, k, writes = sel.demo_id, sel.k, sel.writes
    view = wb.demo_view(ctx.ws, demo_id)
    k = _clamp(view, k)
    strip, header, scrub, flagged, note, positions = _demo_panels(view, k)
    keyframe = _keyframe_panels(ctx, view, k, camera)
    demos = ctx.ws.demos()
    rest = (episodes(ctx, *filters), wb.skill_frequency_figure(demos), wb.coverage_figure(demos))
    if sel.writes != writes:
        return tuple(gr.skip() for _ in range(6 + 5 + 3))
    if sel.demo_id != demo_id:
        return (*(gr.skip() for _ in range(11)), *rest)
    if sel.k != k:
        return (strip, header, gr.skip(), flagged, note, positions, *(gr.skip() for _ in range(5)), *rest)
    return (strip, header, scrub, flagged, note, positions, *keyframe, *rest)


def step_keyframe(sel: Selection, k: Any, step: int) -> int:
    """Keyframe k + step, kept within the open demo's 0..K (the slider rejects anything else,
    and every panel reading it would then show an error)."""
    if not sel.demo_id:
        return 0
    return int(max(0, min(sel.kmax, int(k or 0) + step)))


def filtered(ctx: UIContext, current: str | None, *filters: Any) -> tuple[list[list[Any]], Any]:
    """(episode rows, the demo dropdown): the dropdown offers the rows' demos, and a demo the
    filter hides is replaced by the first one shown (nothing matches: the open demo stays)."""
    rows = episodes(ctx, *filters)
    ids = [r[0] for r in rows]
    if not ids:
        return rows, gr.Dropdown()
    return rows, gr.Dropdown(choices=ids, value=current if current in ids else ids[0])


def check(ctx: UIContext, sel: Selection, text: str) -> str:
    if not sel.demo_id or sel.k == 0:
        return "select a segment (keyframe 1..K) to edit its label"
    if not text.strip():
        return "type a label such as Grasp[red_block] or Place[red_block, plate]"
    return wb.check_label(ctx.ws, sel.demo_id, sel.k - 1, text).message


def _wrote(sel: Selection, version: int) -> None:
    sel.version = version
    sel.writes += 1


def _need_demo(sel: Selection) -> None:
    if not sel.demo_id:
        raise gr.Error("pick a demo in the episode list first")


def save(ctx: UIContext, sel: Selection, text: str, user: str = "human") -> str:
    if not sel.demo_id or sel.k == 0:
        raise gr.Error("select a segment (keyframe 1..K) to save its label")
    k = sel.k
    try:
        version = wb.save_label(ctx.ws, sel.demo_id, k - 1, text, sel.version, user=user)
    except Exception as e:
        if type(e).__name__ == "LabelConflictError":
            raise gr.Error(
                f"{e} Reload the demo to see their change, then edit again.", print_exception=False
            ) from None
        raise
    _wrote(sel, version)
    return f"saved segment {k}: {text.strip()} (version {version})"


def undo(ctx: UIContext, sel: Selection) -> str:
    _need_demo(sel)
    msg = wb.undo(ctx.ws, sel.demo_id, sel.version)
    _wrote(sel, ctx.ws.store.demo_version(sel.demo_id))
    return msg


def redo(ctx: UIContext, sel: Selection) -> str:
    _need_demo(sel)
    msg = wb.redo(ctx.ws, sel.demo_id, sel.version)
    _wrote(sel, ctx.ws.store.demo_version(sel.demo_id))
    return msg


def reviewed(ctx: UIContext, sel: Selection) -> str:
    _need_demo(sel)
    _wrote(sel, wb.mark_reviewed(ctx.ws, sel.demo_id, sel.version))
    return "labels marked as reviewed"


def flag(ctx: UIContext, sel: Selection, flagged: bool, note: str) -> str:
    _need_demo(sel)
    _wrote(sel, wb.set_flag(ctx.ws, sel.demo_id, flagged, note, sel.version))
    return "flagged for review" if flagged else "flag cleared"


def save_positions(ctx: UIContext, sel: Selection, text: str) -> str:
    _need_demo(sel)
    version, msg = wb_positions.save_positions(ctx.ws, sel.demo_id, text, sel.version)
    _wrote(sel, version)
    return msg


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
    sel = gr.State(Selection())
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
            info = gr.Markdown(elem_id="kf-info")
            label = gr.Textbox(label="skill label", placeholder="Grasp[red_block]", elem_id="label-edit")
            verdict = gr.Markdown(elem_id="label-verdict")
            with gr.Row():
                save_b = gr.Button("Save", variant="primary", elem_id="label-save")
                undo_b = gr.Button("Undo", elem_id="label-undo")
                redo_b = gr.Button("Redo", elem_id="label-redo")
                review_b = gr.Button("Accept all (mark reviewed)", elem_id="label-reviewed")
            status = gr.Markdown(elem_id="label-status")
            with gr.Row():
                flag_c = gr.Checkbox(label="flag this demo", elem_id="flag-box")
                flag_note = gr.Textbox(label="flag note", scale=3, elem_id="flag-note")
                flag_b = gr.Button("Set flag", size="sm", elem_id="flag-set")
            with gr.Row():
                positions = gr.Textbox(
                    label="object positions at o_0 (name: x, y, z in metres; name: none removes)",
                    lines=2,
                    scale=3,
                    elem_id="positions-edit",
                )
                positions_b = gr.Button("Save positions", size="sm", elem_id="positions-save")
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
        export_b = gr.Button("Export labels (JSON)", elem_id="labels-export")
        export_f = gr.File(label="labels.json", elem_id="labels-file")
    with gr.Row():
        freq = gr.Plot(value=wb.skill_frequency_figure(ws.demos()), label="skill frequency")
        cov = gr.Plot(value=wb.coverage_figure(ws.demos()), label="label coverage")

    filters = [f_task, f_split, f_skill, f_status, f_flag]
    for f in filters:
        f.change(ui_handler(lambda d, *a: filtered(ctx, d, *a)), [demo_id, *filters], [table, demo_id])

    demo_out = [strip, header, scrub, flag_c, flag_note, positions]
    kf_out = [image, views, label, info, verdict]
    store_out = [table, freq, cov]
    demo_id.change(
        ui_handler(lambda s, d, cam: open_all(ctx, s, d, cam)),
        [sel, demo_id, camera],
        demo_out + kf_out,
        api_name="open_demo",
    )

    def _load(s: Selection, d: str | None, cam: str, *f: Any) -> tuple[Any, ...]:
        demos = ctx.ws.demos()
        store = (episodes(ctx, *f), wb.skill_frequency_figure(demos), wb.coverage_figure(demos))
        return (*open_all(ctx, s, d, cam), *store)

    app.load(ui_handler(_load), [sel, demo_id, camera, *filters], demo_out + kf_out + store_out)

    def _pick(rows, evt: gr.SelectData):
        return _rows(rows)[evt.index[0]][0]

    table.select(ui_handler(_pick), table, demo_id)
    prev_ep.click(ui_handler(lambda rows, d: neighbour(ctx, rows, d, -1)), [table, demo_id], demo_id)
    next_ep.click(ui_handler(lambda rows, d: neighbour(ctx, rows, d, +1)), [table, demo_id], demo_id)
    scrub.change(
        ui_handler(lambda s, k, cam: keyframe_panels(ctx, s, k, cam)),
        [sel, scrub, camera],
        kf_out,
        api_name="keyframe",
    )
    # The chosen camera's view replaces the front image; the gallery shows all five.
    camera.change(
        ui_handler(lambda s, k, cam: camera_views(ctx, s, k, cam)), [sel, scrub, camera], [image, views]
    )
    prev_kf.click(lambda k, s: step_keyframe(s, k, -1), [scrub, sel], scrub)
    next_kf.click(lambda k, s: step_keyframe(s, k, +1), [scrub, sel], scrub)
    label.input(ui_handler(lambda s, t: check(ctx, s, t)), [sel, label], verdict, api_name="check_label")

    # Every write shows its status line, then everything that depends on the store, read again.
    def _then_refresh(event: Any) -> None:
        event.success(
            ui_handler(lambda s, cam, *f: after_write(ctx, s, cam, *f)),
            [sel, camera, *filters],
            demo_out + kf_out + store_out,
        )

    _then_refresh(
        save_b.click(ui_handler(lambda s, t: save(ctx, s, t)), [sel, label], status, api_name="save_label")
    )
    _then_refresh(undo_b.click(ui_handler(lambda s: undo(ctx, s)), sel, status))
    _then_refresh(redo_b.click(ui_handler(lambda s: redo(ctx, s)), sel, status))
    _then_refresh(review_b.click(ui_handler(lambda s: reviewed(ctx, s)), sel, status))
    _then_refresh(
        flag_b.click(ui_handler(lambda s, f, n: flag(ctx, s, f, n)), [sel, flag_c, flag_note], status)
    )
    _then_refresh(
        positions_b.click(
            ui_handler(lambda s, t: save_positions(ctx, s, t)),
            [sel, positions],
            status,
            api_name="save_positions",
        )
    )
    export_b.click(ui_handler(lambda: export(ctx)), None, export_f)
    _lerobot_section(ctx)


def _lerobot_section(ctx: UIContext) -> None:
    """Import a LeRobot dataset into a new library, and export this library as one."""
    from dr_core.decompose.importers.lerobot import LABEL_MODES
    from dr_core.workbench import importing
    from ui import review_servers
    from ui.access import policy_of

    with gr.Accordion("Your own demos: LeRobot import and export", open=False, elem_id="lerobot"):
        gr.Markdown(
            "Reads a LeRobot dataset folder (format v3.0 or v2.1) with lerobot's own dataset class "
            "into a **new** "
            "library: keyframes by the paper's rule, labels from the dataset's subtasks or proposed by "
            "the rule annotator (shown as *proposed* until reviewed). Export writes this library as a "
            "LeRobot dataset, the labels as its subtasks. Both need lerobot's env "
            "(`bash scripts/setup.sh lerobot`)."
        )
        with gr.Row():
            src = gr.Textbox(
                label="LeRobot dataset folder", placeholder="~/lerobot/my_dataset", elem_id="lerobot-src"
            )
            out = gr.Textbox(
                label="new library folder", placeholder="~/libraries/mine", elem_id="lerobot-out"
            )
            modes = [m for m in LABEL_MODES if m != "vlm" or ctx.vlm is not None]  # vlm: app.py --vlm
            labels = gr.Radio(modes, value="auto", label="labels", elem_id="lerobot-labels")
            import_b = gr.Button("Import", elem_id="lerobot-import")
        import_r = gr.Textbox(label="import report", lines=5, elem_id="lerobot-report")
        with gr.Row():
            open_b = gr.Button("Open the new library for review", elem_id="lerobot-open")
            open_r = gr.Markdown(elem_id="lerobot-open-link")
        with gr.Row():
            dest = gr.Textbox(
                label="new dataset folder", placeholder="~/lerobot/exported", elem_id="lerobot-dest"
            )
            export_b = gr.Button("Export this library", elem_id="lerobot-export")
        export_r = gr.Textbox(label="export report", lines=3, elem_id="lerobot-export-report")

    def _steps(progress: gr.Progress):
        return lambda i, total, what: progress((i, total), desc=what)

    def _import(src_: str, out_: str, labels_: str, progress=gr.Progress()):  # noqa: B008 - Gradio's idiom
        policy = policy_of(ctx)  # no login: only folders under the library or a --data-root
        s, o = policy.check_path(src_, "LeRobot dataset folder"), policy.check_path(out_, "library folder")
        return importing.import_lerobot_folder(
            str(s), str(o), labels_, vlm=ctx.vlm, progress=_steps(progress)
        )

    def _export(dest_: str, progress=gr.Progress()):  # noqa: B008
        d = policy_of(ctx).check_path(dest_, "dataset folder")
        return importing.export_lerobot_library(ctx.ws.root, str(d), progress=_steps(progress))

    def _open(out_: str, request: gr.Request, progress=gr.Progress()):  # noqa: B008
        o = policy_of(ctx).check_path(out_, "library folder")
        progress(0.1, desc="starting a dashboard for the new library")
        return review_servers.open_for_review(ctx.review, str(o), request.headers.get("host", ""))

    import_b.click(ui_handler(_import), [src, out, labels], import_r, api_name="import_lerobot")
    open_b.click(ui_handler(_open), out, open_r, api_name="open_for_review")
    export_b.click(ui_handler(_export), dest, export_r, api_name="export_lerobot")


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
