"""Rollout: run a predictor in the sim and watch it live in the embedded viser view."""

from typing import Any

import gradio as gr

from dr_core.workbench.rollout import STEP_COLUMNS, RolloutJob
from ui.context import UIContext
from ui.errors import ui_handler

PREDICTORS = ["recompose", "icl/sa-icl", "icl/cdl", "icl/ddl", "icl/bs"]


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
):
    if job is not None and job.running:
        raise gr.Error("a rollout is already running in this session; stop it first")
    if ctx.runner is None:
        raise gr.Error("rollouts are not available: the app was started without a rollout runner")
    kind, _, ablation = predictor.partition("/")
    new = ctx.runner.start(
        task,
        int(seed),
        kind,
        ablation or "sa-icl",
        int(max_steps) or None,
        bool(demo_paths),
        env or "mujoco",
        variation=_variation(variation),
    )
    return new, new.header(), "starting…", [], [], gr.Timer(active=True)


def poll(ctx: UIContext, job: RolloutJob | None):
    if job is None:
        return "no rollout yet", [], [], gr.Timer(active=False), gr.Slider(0, 1, value=0)
    done = not job.running
    slider = gr.Slider(
        0,
        max(1, len(job.snapshots)),
        value=len(job.snapshots),
        step=1,
        interactive=done and bool(job.snapshots),
    )
    return job.progress(), job.step_rows(), job.images(), gr.Timer(active=not done), slider


def stop(job: RolloutJob | None) -> str:
    if job is None or not job.running:
        return "nothing is running"
    job.stop.set()
    return "stopping after the current step…"


def replay(ctx: UIContext, job: RolloutJob | None, step: float) -> Any:
    if job is None or job.running or ctx.runner is None:
        return None
    return ctx.runner.replay(job, int(step))


def iframe(url: str) -> str:
    if not url:
        return "<p>The 3D view is off (start the app with a viser port).</p>"
    return (
        f'<iframe id="viser-frame" src="{url}" style="width:100%;height:480px;border:1px solid #ddd;'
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
        ui_handler(lambda j, t, s, p, m, d, e, v: start(ctx, j, t, s, p, m, d, e, v)),
        [job, task, seed, predictor, max_steps, demo_paths, env, variation],
        [job, header, progress, steps, cams, timer],
        api_name="start_rollout",
    )
    timer.tick(
        ui_handler(lambda j: (*poll(ctx, j), j.header() if j is not None else "")),
        job,
        [progress, steps, cams, timer, slider, header],
        api_name="poll_rollout",
    )
    stop_b.click(stop, job, progress, api_name="stop_rollout")
    slider.release(ui_handler(lambda j, s: replay(ctx, j, s)), [job, slider], replay_img)
    ctx.rollout_view = view  # the settings tab re-renders it when the public URL changes
