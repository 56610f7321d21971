"""Rollout: run a predictor in the sim and watch it live in the embedded viser view."""

from typing import Any

import gradio as gr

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
):
    if job is not None and job.running:
        raise gr.Error("a rollout is already running in this session; stop it first")
    if ctx.runner is None:
        raise gr.Error("rollouts are not available: the app was started without a rollout runner")
    new = ctx.runner.start(
        task,
        int(seed),
        predictor,  # a registry name; the runner parses it into a Method
        None,
        int(max_steps) or None,
        bool(demo_paths),
        env or "mujoco",
        variation=_variation(variation),
        speed=float(speed or 1),
        record=bool(record),
    )
    return new, new.header(), "starting…", [], [], gr.Timer(active=True)


def poll(ctx: UIContext, job: RolloutJob | None):
    if job is None:
        return "no rollout yet", [], [], gr.Timer(active=False), gr.Slider(0, 1, value=0)
    job.watch()  # the tab shows it from now on: start its playback
    done = not job.active  # computed and, in the 3D view, played to the end
    shown = len(job.images())
    slider = gr.Slider(
        0,
        max(1, shown),
        value=shown,
        step=1,
        interactive=done and bool(job.snapshots),
    )
    return job.progress(), job.step_rows(), job.images(), gr.Timer(active=not done), slider


def playback_controls(ctx: UIContext, job: RolloutJob | None) -> tuple[Any, Any, Any, Any]:
    """The scrub slider (sim seconds), the pause button's label, whose run the view shows, and
    the recordings list (refreshed once a run ends)."""
    pb = job.playback if job is not None else None
    note = ctx.runner.view_note(job) if ctx.runner is not None else ""
    if pb is None:
        scrub = gr.Slider(0, 1, value=0, interactive=False)
        button = gr.Button("Pause")
    else:
        scrub = gr.Slider(0, max(0.1, round(pb.duration_s, 2)), value=round(pb.position, 2), interactive=True)
        button = gr.Button("Play" if pb.paused or pb.done else "Pause")
    recs = (
        gr.Dropdown(choices=ctx.runner.recordings())
        if ctx.runner is not None and (job is None or not job.active)
        else gr.Dropdown()
    )
    return scrub, button, note, recs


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
    if not url:
        return "<p>The 3D view is off (start the app with a viser port).</p>"
    return (
        f'<iframe id="viser-frame" src="{url}" style="width:100%;height:560px;border:1px solid #ddd;'
        f'border-radius:6px" title="live 3D view"></iframe><p style="font-size:12px">3D view: '
        f'<a href="{url}" target="_blank">{url}</a> (set a public URL in Settings when tunnelling)</p>'
    )


def build(ctx: UIContext) -> None:
    from dr_core.envs import task_names

    job = gr.State(None)
    tasks = task_names("unseen") + task_names("seen")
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
    cams = gr.Gallery(
        label="front camera per step",
        columns=12,
        rows=1,
        height=140,
        object_fit="contain",
        allow_preview=True,
    )
    slider = gr.Slider(0, 1, value=0, step=1, label="replay step", interactive=False, elem_id="ro-replay")
    replay_img = gr.Image(label="replayed step", height=192, interactive=False)
    timer = gr.Timer(0.5, active=False)

    run_b.click(
        ui_handler(lambda j, t, s, p, m, d, e, v, sp, r: start(ctx, j, t, s, p, m, d, e, v, sp, r)),
        [job, task, seed, predictor, max_steps, demo_paths, env, variation, speed, record],
        [job, header, progress, steps, cams, timer],
        api_name="start_rollout",
    )
    timer.tick(
        ui_handler(
            lambda j: (*poll(ctx, j), j.header() if j is not None else "", *playback_controls(ctx, j))
        ),
        job,
        [progress, steps, cams, timer, slider, header, scrub, pause_b, view_note, recordings],
        api_name="poll_rollout",
        show_progress="hidden",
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
    # The list is read when opened: another session's run may have been recorded since.
    recordings.focus(
        lambda: gr.Dropdown(choices=ctx.runner.recordings() if ctx.runner is not None else []),
        None,
        recordings,
        show_progress="hidden",
    )
    # A session that has not run anything still learns whose run the shared view shows.
    note_timer = gr.Timer(2.0, active=bool(ctx.viser_url) and ctx.runner is not None)
    note_timer.tick(
        lambda j: ctx.runner.view_note(j) if ctx.runner is not None else "",
        job,
        view_note,
        show_progress="hidden",
    )
    replay_rec_b.click(
        ui_handler(lambda j, n, sp: replay_recording(ctx, j, n, sp)),
        [job, recordings, speed],
        [job, header, progress, steps, cams, timer],
        api_name="replay_recording",
    )
    slider.release(ui_handler(lambda j, s: replay(ctx, j, s)), [job, slider], replay_img)
    ctx.rollout_view = view  # the settings tab re-renders it when the public URL changes
