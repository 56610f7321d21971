"""Rollout: run a predictor in the sim and watch it live in the embedded viser view."""

import html
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gradio as gr
from gradio.context import Context

from dr_core.methods import method_names
from dr_core.viz.player import SPEEDS
from dr_core.workbench.rollout import STEP_COLUMNS, RolloutJob
from ui.context import UIContext
from ui.errors import ui_handler

# The method registry (recompose, then the paper's ICL table from the full method down).
PREDICTORS = ["recompose", *reversed(method_names("icl"))]


def available_envs() -> list[str]:
    """The MuJoCo suite always; RLBench when it is installed (the xArm has its own tab)."""
    import importlib.util

    envs = ["mujoco"]
    if importlib.util.find_spec("rlbench") is not None:
        envs.append("rlbench")
    return envs


def _variation(value: Any) -> int | None:
    """The variation field: empty (or -1) means the one the seed draws."""
    if value is None or value == "" or int(value) < 0:
        return None
    return int(value)


def start(
    ctx: UIContext,
    job: RolloutJob | None,
    task: str,
    seed: float,
    predictor: str,
    max_steps: float,
    demo_paths: bool,
    env: str = "mujoco",
    variation: float | None = None,
    speed: str | float = "1",
    record: bool = True,
    report: Callable[[str], None] | None = None,
):
    if job is not None and job.running:
        raise gr.Error("a rollout is already running in this session; stop it first")
    if ctx.runner is None:
        raise gr.Error("rollouts are not available: the app was started without a rollout runner")
    new = ctx.runner.start(
        task,
        int(seed),
        predictor,  # a registry name; the runner parses it into the run's predictor
        None,
        int(max_steps) or None,
        bool(demo_paths),
        env or "mujoco",
        variation=_variation(variation),
        speed=float(speed or 1),
        record=bool(record),
        report=report,
    )
    return new, new.header(), new.progress(), [], [], gr.Timer(active=True)


@dataclass
class Shown:
    """What one page shows of its run, so a poll re-sends only what changed (the camera strip
    is the costly part: every image is encoded again each time it is sent)."""

    key: tuple[Any, ...] = ()  # (run id, step shown, finished): the strip, rows and replay slider
    header: str | None = None
    button: str | None = None
    note: str | None = None
    recordings: tuple[str, ...] | None = None
    picked: str = ""  # the run whose recording this page last selected in the list


def poll(ctx: UIContext, job: RolloutJob | None, shown: Shown | None = None) -> tuple[Any, ...]:
    """One refresh of the tab: (status, steps, strip, timer, replay slider, header, scrub,
    pause label, view note, recordings, shown). Status and steps always come (small, and the
    API's callers read them); the rest only when it changed."""
    shown = shown or Shown()
    skip = gr.skip()
    if job is None:
        return ("no rollout yet", [], skip, gr.Timer(active=False), skip, skip, skip, skip, skip, skip, shown)
    job.watch()  # the tab shows it from now on: start its playback
    # One reading for the status line, the rows, the strip and the 3D view's overlay.
    status = ctx.runner.publish(job) if ctx.runner is not None else job.status()
    done = not job.active  # computed and, in the 3D view, played to the end
    key = (job.run_id, status.step, done)
    strip = slider = skip
    if key != shown.key:
        shown.key = key
        strip = job.images(status.step)
        slider = gr.Slider(
            0,
            max(1, len(strip)),
            value=len(strip),
            step=1,
            interactive=done and bool(job.snapshots),
        )
    header = job.header()
    header_out = skip if header == shown.header else header
    shown.header = header
    pb = job.playback
    if pb is None:
        scrub = gr.Slider(0, 1, value=0, interactive=False)
        label = "Pause"
    else:
        scrub = gr.Slider(0, max(0.1, round(pb.duration_s, 2)), value=round(pb.position, 2), interactive=True)
        label = "Play" if pb.paused or pb.done else "Pause"
    button = skip if label == shown.button else gr.Button(label)
    shown.button = label
    note = ctx.runner.view_note(job) if ctx.runner is not None else ""
    note_out = skip if note == shown.note else note
    shown.note = note
    recs = recordings_update(ctx, shown, job) if done else skip
    return (
        status.text(),
        job.step_rows(status.step),
        strip,
        gr.Timer(active=not done),
        slider,
        header_out,
        scrub,
        button,
        note_out,
        recs,
        shown,
    )


def recordings_update(
    ctx: UIContext, shown: Shown, job: RolloutJob | None = None, newest: bool = False
) -> Any:
    """The recorded-runs list when it changed: a run of this page that was just recorded is
    selected (ready to replay), and ``newest`` selects the newest one (a fresh page)."""
    names = tuple(ctx.runner.recordings()) if ctx.runner is not None else ()
    mine = job.recording.name if job is not None and job.recording is not None else ""
    pick = mine if mine and mine != shown.picked and mine in names else ""
    if newest and names and not pick:
        pick = names[0]
    if names == shown.recordings and not pick:
        return gr.skip()
    shown.recordings = names
    if pick:
        shown.picked = mine or shown.picked
        return gr.Dropdown(choices=list(names), value=pick)
    return gr.Dropdown(choices=list(names))


def stop(ctx: UIContext, job: RolloutJob | None) -> str:
    if job is None or not job.active:
        return "nothing is running"
    if ctx.runner is None:
        job.stop.set()
        return "stopping…"
    return ctx.runner.stop(job)  # says "stopping…" at once; the next poll tells the outcome


def replay_recording(ctx: UIContext, job: RolloutJob | None, name: str, speed: str | float):
    if job is not None and job.running:
        raise gr.Error("a rollout is running in this session; stop it first")
    if ctx.runner is None:
        raise gr.Error("rollouts are not available: the app was started without a rollout runner")
    new = ctx.runner.play_recording(name, float(speed or 1))
    return new, new.header(), new.progress(), [], [], gr.Timer(active=True)


def replay(ctx: UIContext, job: RolloutJob | None, step: float) -> Any:
    if job is None or job.running or ctx.runner is None:
        return None
    return ctx.runner.replay(job, int(step))


def iframe(url: str) -> str:
    """The embedded 3D view of ``url`` (an http(s) address), escaped for HTML; anything else is
    refused with a message saying what is accepted."""
    if not url:
        return "<p>The 3D view is off (start the app with a viser port).</p>"
    try:
        parts = urllib.parse.urlsplit(url.strip())
    except ValueError:
        parts = None
    if parts is None or parts.scheme.lower() not in ("http", "https") or not parts.netloc:
        return (
            "<p>The 3D view's URL is refused: it must be an http:// or https:// address with a host, "
            f"e.g. http://127.0.0.1:8081; got <code>{html.escape(url, quote=True)}</code></p>"
        )
    safe = html.escape(url.strip(), quote=True)
    return (
        f'<iframe id="viser-frame" src="{safe}" style="width:100%;height:560px;border:1px solid #ddd;'
        f'border-radius:6px" title="live 3D view"></iframe><p style="font-size:12px">3D view: '
        f'<a href="{safe}" target="_blank" rel="noopener">{safe}</a> (set a public URL in Settings when '
        "tunnelling)</p>"
    )


def build(ctx: UIContext) -> None:
    from dr_core.envs import menu_task_names

    job = gr.State(None)
    tasks = menu_task_names()
    with gr.Row():
        env = gr.Dropdown(
            available_envs(),
            value="mujoco",
            label="env",
            info="mujoco: the embedded suite; rlbench once installed (docs/backends.md); xArm: its own tab",
        )
        task = gr.Dropdown(tasks, value=tasks[0] if tasks else None, label="task", elem_id="ro-task")
        seed = gr.Number(0, precision=0, label="seed")
        predictor = gr.Dropdown(
            PREDICTORS,
            value="recompose",
            label="predictor",
            elem_id="ro-predictor",
            info="recompose needs no LLM; icl/* use the configured LLM",
        )
        variation = gr.Number(
            -1,
            precision=0,
            label="variation (-1: the seed's)",
            info="which variant of the task (e.g. which block); the oracle plan follows it",
            elem_id="ro-variation",
        )
        max_steps = gr.Number(0, precision=0, label="step limit (0: the task's)", elem_id="ro-max-steps")
        demo_paths = gr.Checkbox(label="show retrieved demos' paths")
    with gr.Row():
        run_b = gr.Button("Run", variant="primary", elem_id="ro-run")
        stop_b = gr.Button("Stop", variant="stop", elem_id="ro-stop")
        record = gr.Checkbox(
            True, label="record (saved under the library's recordings/)", elem_id="ro-record"
        )
    with gr.Row():
        speed = gr.Radio(
            [str(s).rstrip("0").rstrip(".") for s in SPEEDS],
            value="1",
            label="playback speed (× real time)",
            elem_id="ro-speed",
        )
        pause_b = gr.Button("Pause", elem_id="ro-pause", size="sm")
        scrub = gr.Slider(0, 1, value=0, step=0.05, label="playback (sim s)", elem_id="ro-scrub")
    with gr.Row():
        recordings = gr.Dropdown(
            ctx.runner.recordings() if ctx.runner is not None else [],
            label="recorded runs",
            elem_id="ro-recordings",
        )
        replay_rec_b = gr.Button("Replay recording", elem_id="ro-replay-recording", size="sm")
    view_note = gr.Markdown("", elem_id="ro-view-note")
    view = gr.HTML(iframe(ctx.viser_url), elem_id="ro-view")
    header = gr.Markdown("", elem_id="ro-instruction")
    progress = gr.Markdown("no rollout yet", elem_id="ro-progress")
    steps = gr.Dataframe(headers=STEP_COLUMNS, interactive=False, label="steps", elem_id="ro-steps")
    # Whole frames, one column width each even for a one-step strip (fit_columns would stretch
    # the first frame over the whole row).
    cams = gr.Gallery(
        label="front camera per step",
        columns=12,
        rows=1,
        height=140,
        object_fit="contain",
        fit_columns=False,
        allow_preview=True,
    )
    slider = gr.Slider(0, 1, value=0, step=1, label="replay step", interactive=False, elem_id="ro-replay")
    replay_img = gr.Image(label="replayed step", height=192, interactive=False)
    timer = gr.Timer(0.5, active=False)

    shown = gr.State(None)  # what this page shows of its run (see Shown)

    @ui_handler
    def _start(j, t, s, p, m, d, e, v, sp, r, progress=gr.Progress()):  # noqa: B008 - Gradio's idiom
        out = start(ctx, j, t, s, p, m, d, e, v, sp, r, report=lambda text: progress(None, desc=text))
        return (*out, Shown())

    run_b.click(
        _start,
        [job, task, seed, predictor, max_steps, demo_paths, env, variation, speed, record],
        [job, header, progress, steps, cams, timer, shown],
        api_name="start_rollout",
    )
    # Every session polls the same handler: no limit, so one page's poll never waits on another's.
    timer.tick(
        ui_handler(lambda j, sh: poll(ctx, j, sh)),
        [job, shown],
        [progress, steps, cams, timer, slider, header, scrub, pause_b, view_note, recordings, shown],
        api_name="poll_rollout",
        show_progress="hidden",
        concurrency_limit=None,
    )
    # Stop answers at once (no queue behind a running handler) and cancels the LLM request.
    stop_b.click(lambda j: stop(ctx, j), job, progress, api_name="stop_rollout", queue=False)
    speed.change(
        ui_handler(lambda j, v: ctx.runner.set_speed(j, float(v)) if ctx.runner else None), [job, speed], None
    )

    def _pause(j):
        state = ctx.runner.toggle_pause(j) if ctx.runner is not None else "nothing to play"
        return gr.Button("Play" if state != "playing" else "Pause"), gr.Timer(
            active=j is not None and j.active
        )

    pause_b.click(ui_handler(_pause), job, [pause_b, timer], api_name="pause_rollout")
    scrub.release(
        ui_handler(lambda j, t: (ctx.runner.seek(j, t) if ctx.runner else None, gr.Timer(active=True))[1]),
        [job, scrub],
        timer,
    )
    # The recorded runs: listed on every page load (the newest selected), after each run of
    # this page (its recording selected), and every few seconds (another session's runs).
    page = Context.root_block  # the gr.Blocks being built: its load event is each page load

    def _listed(sh, newest=False):
        sh = sh or Shown()
        return recordings_update(ctx, sh, newest=newest), sh

    if page is not None:
        page.load(lambda sh: _listed(sh, newest=True), shown, [recordings, shown], show_progress="hidden")
    # A session that has not run anything still learns whose run the shared view shows.
    note_timer = gr.Timer(2.0, active=ctx.runner is not None)
    note_timer.tick(
        lambda j, sh: (ctx.runner.view_note(j) if ctx.runner is not None else "", *_listed(sh)),
        [job, shown],
        [view_note, recordings, shown],
        show_progress="hidden",
        concurrency_limit=None,
    )
    replay_rec_b.click(
        ui_handler(lambda j, n, sp: (*replay_recording(ctx, j, n, sp), Shown())),
        [job, recordings, speed],
        [job, header, progress, steps, cams, timer, shown],
        api_name="replay_recording",
    )
    slider.release(ui_handler(lambda j, s: replay(ctx, j, s)), [job, slider], replay_img)
    ctx.rollout_view = view  # the settings tab re-renders it when the public URL changes
