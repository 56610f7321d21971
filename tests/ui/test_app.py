"""The dashboard as a real Gradio server, driven through gradio_client."""

from __future__ import annotations

import socket
import time

import pytest

gr = pytest.importorskip("gradio")
pytest.importorskip("mujoco")
from gradio_client import Client  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def client(ws):
    from dr_core.workbench.rollout import RolloutRunner
    from ui.app import build_app
    from ui.context import UIContext

    ctx = UIContext(ws=ws, runner=RolloutRunner(ws, None))
    app = build_app(ctx)
    port = free_port()
    from ui.app import launch_kwargs

    app.launch(
        server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True, **launch_kwargs(ctx)
    )
    try:
        yield Client(f"http://127.0.0.1:{port}/", verbose=False), ctx
    finally:
        app.close()


def test_library_tab_open_check_and_save(client):
    c, ctx = client
    demo = ctx.ws.demos()[0]
    out = c.predict(demo.id, api_name="/open_demo")
    header = out[1]
    assert demo.id in header and demo.instruction in header
    unknown = c.predict("Reach[nothing]", api_name="/check_label")
    assert "error: object(s) ['nothing'] not in the scene" in unknown
    assert c.predict(str(demo.skills[0]), api_name="/check_label") == "valid"  # its own label
    verdict = c.predict("Fly[x]", api_name="/check_label")
    assert "unknown verb 'Fly'" in verdict
    other = next(o for o in sorted(demo.keyframes[0].scene) if o not in demo.skills[0].objects)
    status = c.predict(f"Reach[{other}]", api_name="/save_label")
    assert f"saved segment 1: Reach[{other}]" in status
    assert str(ctx.ws.store.get_demo(demo.id).skills[0]) == f"Reach[{other}]"


def test_bad_save_is_a_clear_error_not_a_traceback(client):
    c, ctx = client
    c.predict(ctx.ws.demos()[0].id, api_name="/open_demo")
    with pytest.raises(Exception) as e:
        c.predict("Fly[x]", api_name="/save_label")
    assert "unknown verb 'Fly'" in str(e.value) and "Traceback" not in str(e.value)


def test_retrieval_tab_pipeline(client):
    from dr_core.envs import task_names

    c, _ = client
    task = task_names("unseen")[0]
    c.predict(task, 0, "random", "sa-icl", api_name="/load_scene")
    plan_text, note = c.predict(api_name="/run_planner")
    assert plan_text and "expert" in note
    ranking, coverage = c.predict(plan_text, "", "", "sa-icl", api_name="/retrieve")
    assert ranking["data"][0][1] == "dynamic"
    prompt, tokens, diff = c.predict(api_name="/build_prompt")
    assert "New task" in prompt and tokens["data"][-1][0] == "total"
    reply, report, actions = c.predict(api_name="/run_llm")
    assert reply.startswith("[[") and "2 action(s)" in report


def test_rollout_tab_runs_and_reports(client):
    from dr_core.envs import task_names

    c, _ = client
    c.predict(task_names("unseen")[0], 0, "recompose", 3, False, "mujoco", api_name="/start_rollout")
    deadline = time.time() + 120
    progress = ""
    while time.time() < deadline:
        progress, steps, *_ = c.predict(api_name="/poll_rollout")
        if progress.startswith(("SUCCESS", "FAILED", "error")):
            break
        time.sleep(0.5)
    assert progress.startswith(("SUCCESS", "FAILED")), progress
    assert 1 <= len(steps["data"]) <= 3


def test_settings_validate_hyperparameters(client):
    c, ctx = client
    with pytest.raises(Exception, match=r"alpha must be a number in \[0, 1\]"):
        c.predict(2.0, 0.7, 0.5, 0.03, 17, 3, True, api_name="/apply_hyperparameters")
    msg = c.predict(0.3, 0.7, 0.5, 0.03, 10, 2, True, api_name="/apply_hyperparameters")
    assert "alpha=0.3" in msg and ctx.ws.config.retrieval.k_sim == 10


def test_settings_report_a_missing_gguf_file_and_keep_the_backends(client):
    c, ctx = client
    before = ctx.ws.run
    with pytest.raises(Exception, match="GGUF file not found: /nowhere/qwen.gguf"):
        c.predict("llama-cpp", "/nowhere/qwen.gguf", "", "none", "expert", api_name="/apply_backends")
    assert ctx.ws.run == before


def test_the_library_folder_may_be_served(ws):
    # Gradio refuses to serve files outside cwd and /tmp unless allowed: the default library
    # lives in the user cache, so its folder must be allowed at launch.
    from ui.app import launch_kwargs
    from ui.context import UIContext

    ctx = UIContext(ws=ws)
    allowed = launch_kwargs(ctx)["allowed_paths"]
    # Only the image folder, never the folder holding library.db (see tests/security).
    assert str(ws.root.resolve() / "images") in allowed and str(ws.root) not in allowed


def test_one_live_rollout_at_a_time_in_the_shared_3d_view(ws):
    import viser

    from dr_core.envs import task_names
    from dr_core.exceptions import DRError
    from dr_core.workbench.rollout import RolloutRunner

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        runner = RolloutRunner(ws, server)
        task = task_names("unseen")[0]
        job = runner.start(task, 0, "recompose", max_steps=2)
        with pytest.raises(DRError, match="the 3D view is showing another rollout"):
            runner.start(task, 1, "recompose", max_steps=2)
        job.thread.join(timeout=120)
        assert job.result is not None and len(job.snapshots) == len(job.steps) >= 1
        assert runner.replay(job, 1) is not None  # a finished rollout replays step by step
        job2 = runner.start(task, 1, "recompose", max_steps=1)  # free again once it ended
        job2.thread.join(timeout=120)
    finally:
        server.stop()


def test_rlbench_import_through_the_dashboard(client, tmp_path):
    from tests.rlbench_fixture import write_dataset
    from ui.access import AccessPolicy

    c, ctx = client
    ctx.access = AccessPolicy.make(login=False, data_roots=[tmp_path])  # as --data-root
    write_dataset(tmp_path / "rlbench", episodes=1)
    summary = c.predict(str(tmp_path / "rlbench"), str(tmp_path / "imported"), "", api_name="/import_rlbench")
    assert "written to" in summary and (tmp_path / "imported" / "library.db").exists()


def test_settings_refuse_a_model_the_backend_cannot_load(client):
    """transformers takes a model folder or hub id, llama-cpp a .gguf file: the other kind is
    refused with a message naming what is valid, and the backends stay as they were."""
    c, ctx = client
    before = ctx.ws.run
    tmp_path = ctx.ws.root / "models"  # inside the data root: no login needed
    tmp_path.mkdir()
    gguf = tmp_path / "qwen.gguf"
    gguf.write_bytes(b"GGUF")
    with pytest.raises(Exception, match="transformers backend takes a model folder .* choose LLM llama-cpp"):
        c.predict("transformers", str(gguf), "", "none", "expert", api_name="/apply_backends")
    hf = tmp_path / "hf-model"
    hf.mkdir()
    (hf / "config.json").write_text("{}")
    with pytest.raises(Exception, match="llama-cpp backend takes a .gguf file.*goes with LLM transformers"):
        c.predict("llama-cpp", str(hf), "", "none", "expert", api_name="/apply_backends")
    with pytest.raises(Exception, match=r"that folder holds qwen.gguf: give one of them"):
        c.predict("llama-cpp", str(tmp_path), "", "none", "expert", api_name="/apply_backends")
    assert ctx.ws.run == before


def test_array_images_reach_the_cache_whole(ws, tmp_path):
    """The rollout's camera strip is sent as arrays on every poll; Gradio rewrote each cached
    file in place, so a browser could read one half-written (h11: "Too little data for
    declared Content-Length"). After build_app the file is written once, atomically."""
    import os
    import threading

    import numpy as np
    from gradio import processing_utils

    from ui.app import build_app
    from ui.context import UIContext

    build_app(UIContext(ws=ws))
    rng = np.random.default_rng(0)
    arr = rng.integers(0, 255, (192, 192, 3), dtype=np.uint8)  # noise: a large file
    path = processing_utils.save_img_array_to_cache(arr, str(tmp_path))
    size, inode = os.path.getsize(path), os.stat(path).st_ino
    short, stop = [], threading.Event()

    def read() -> None:
        while not stop.is_set():
            n = len(open(path, "rb").read())
            if n != size:
                short.append(n)

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for _ in range(50):  # as 50 polls re-sending the same strip image
            assert processing_utils.save_img_array_to_cache(arr, str(tmp_path)) == path
    finally:
        stop.set()
        reader.join()
    assert not short and os.stat(path).st_ino == inode  # never rewritten, never seen short
    other = processing_utils.save_img_array_to_cache(arr[::-1].copy(), str(tmp_path))
    assert other != path and os.path.getsize(other) > 0 and not list(tmp_path.rglob(".image.*"))


def test_errors_are_shown_as_typed_in_toasts():
    """Gradio renders a toast as HTML: every message goes out escaped, exactly once."""
    from dr_core.exceptions import DRError
    from ui.errors import ui_handler

    @ui_handler
    def inner():
        raise DRError("give the folder holding <task>/... episode folders & more")

    @ui_handler
    def plain():
        raise gr.Error("a <b> tag")

    outer = ui_handler(inner)  # nested handlers must not escape twice
    with pytest.raises(gr.Error) as e:
        outer()
    assert e.value.message == "give the folder holding &lt;task&gt;/... episode folders &amp; more"
    with pytest.raises(gr.Error) as e:
        plain()
    assert e.value.message == "a &lt;b&gt; tag"


def test_quick_evaluation_run_writes_only_where_allowed(client, tmp_path):
    """The Evaluation tab's button writes a run: without a login, only into the server's runs
    folder or under a data root."""
    c, _ = client
    *_, status = c.predict(str(tmp_path / "elsewhere"), api_name="/eval_quick_run")
    assert status.startswith(
        f"Quick run not done: runs folder {tmp_path / 'elsewhere'} is outside the folders"
    )
    assert not (tmp_path / "elsewhere").exists()


def test_vlm_labels_are_offered_only_when_the_dashboard_has_a_vlm(ws):
    from ui.app import build_app
    from ui.context import UIContext

    def modes(vlm):
        app = build_app(UIContext(ws=ws, vlm=vlm))
        radio = next(b for b in app.blocks.values() if getattr(b, "elem_id", None) == "lerobot-labels")
        return [value for _, value in radio.choices]

    assert modes(None) == ["auto", "rules", "none"]
    assert modes(object()) == ["auto", "rules", "vlm", "none"]  # app.py --vlm
