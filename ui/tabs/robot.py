"""Real robot and import: drive an xArm6 (dry run by default) and import RLBench demos."""

import gradio as gr

from dr_core.workbench import importing
from dr_core.workbench import robot as wb
from ui.access import policy_of
from ui.context import UIContext
from ui.errors import ui_handler


def build(ctx: UIContext) -> None:
    session = gr.State(wb.RobotSession())
    gr.Markdown(
        "### xArm6\nEvery target is clipped into the safety workspace and speed-capped in dr_core. "
        "Dry run (the default) logs every command and sends none. Real motion needs a login "
        f"(the dashboard runs {'with' if ctx.auth_enabled else 'without'} one), a preview, and a "
        "confirmed arm step."
    )
    with gr.Row():
        ip = gr.Textbox(label="control box IP (empty: offline dry run)", placeholder="192.168.1.200")
        dry = gr.Checkbox(True, label="dry run: log commands, send nothing")
        connect_b = gr.Button("Connect", elem_id="xarm-connect")
    status = gr.Markdown("not connected", elem_id="xarm-status")
    events = gr.Markdown("", elem_id="xarm-events", label="recent events")
    actions = gr.Textbox(
        label="predicted actions (7-int lists, the library's codec)",
        lines=3,
        placeholder="[[50, 40, 30, 0, 36, 36, 1], [50, 40, 20, 0, 36, 36, 0]]",
        elem_id="xarm-actions",
    )
    from_retrieval = gr.Button("Use the last reply of the Retrieval tab", size="sm")
    preview_b = gr.Button("Preview (sends nothing)", elem_id="xarm-preview")
    preview = gr.Dataframe(headers=wb.PREVIEW_COLUMNS, interactive=False, label="safety-checked moves")
    with gr.Row():
        confirm = gr.Checkbox(
            label="the workspace is clear and I checked the preview", elem_id="xarm-confirm"
        )
        arm_b = gr.Button("Arm", elem_id="xarm-arm")
        exec_b = gr.Button("Execute", variant="primary", elem_id="xarm-execute")
    stop_b = gr.Button("STOP", variant="stop", size="lg", elem_id="xarm-stop")
    log = gr.Dataframe(
        headers=wb.LOG_COLUMNS, interactive=False, label="every command, sent or logged", max_height=260
    )
    timer = gr.Timer(1.0, active=False)

    def _connect(s, ip_, dry_):
        policy_of(ctx).check_robot_ip(ip_)  # no login: only --robot-ip addresses
        text = wb.connect(s, ip_, dry_, ctx.auth_enabled)
        return s, text, wb.event_log(s), wb.log_rows(s), gr.Timer(active=True)

    def _preview(s, text):
        rows, poses = wb.preview(s, ctx.ws.codec, text)
        scene = ctx.runner.live_scene() if ctx.runner is not None else None
        if scene is not None:
            scene.show_waypoints(poses, prefix="/robot_preview")
        return s, rows, wb.status_text(s)

    def _from_retrieval(r, *inputs):
        if r is None or not r.parse or not r.parse.get("actions"):
            raise gr.Error("run the LLM in the Retrieval tab first")
        if inputs:  # a reply for another scene, plan or library is refused, saying which
            from dr_core.workbench import retrieval as wb_retrieval
            from ui.tabs import retrieval as retrieval_tab

            wb_retrieval.require_usable(
                ctx.ws, r, retrieval_tab.selection(*inputs), "reply", "Taking the Retrieval tab's reply"
            )
        import json

        return json.dumps(r.parse["actions"])

    connect_b.click(ui_handler(_connect), [session, ip, dry], [session, status, events, log, timer])
    preview_b.click(ui_handler(_preview), [session, actions], [session, preview, status])
    arm_b.click(ui_handler(lambda s, c: wb.arm(s, c)), [session, confirm], status)
    exec_b.click(ui_handler(lambda s: wb.execute(s)), session, status)
    stop_b.click(ui_handler(lambda s: wb.stop(s)), session, status)
    timer.tick(lambda s: (wb.status_text(s), wb.event_log(s), wb.log_rows(s)), session, [status, events, log])
    retrieval_state = getattr(ctx, "retrieval_state", None)
    if retrieval_state is not None:
        inputs = [retrieval_state, *getattr(ctx, "retrieval_inputs", [])]
        from_retrieval.click(ui_handler(_from_retrieval), inputs, actions)

    gr.Markdown(
        "### Import RLBench demos\nReads RLBench episode folders (no CoppeliaSim needed) into a "
        "library, unlabelled and ready for annotation. See docs/backends.md."
    )
    with gr.Row():
        src = gr.Textbox(label="RLBench folder", placeholder="/data/agnostos/train", elem_id="import-src")
        out = gr.Textbox(
            label="library folder to write", placeholder="~/libraries/agnostos", elem_id="import-out"
        )
        tasks = gr.Textbox(label="tasks (empty: all)")
        import_b = gr.Button("Import", elem_id="import-run")
    summary = gr.Textbox(label="import report", lines=6, elem_id="import-summary")

    def _import(src_, out_, tasks_):
        policy = policy_of(ctx)  # no login: only folders under the library or a --data-root
        # The checked, resolved paths go on: a link swapped in after the check is not followed.
        src = policy.check_path(src_, "RLBench folder")
        out = policy.check_path(out_, "library folder")
        return importing.import_rlbench_folder(str(src), str(out), tasks_)[0]

    import_b.click(
        ui_handler(_import),
        [src, out, tasks],
        summary,
        api_name="import_rlbench",
    )
