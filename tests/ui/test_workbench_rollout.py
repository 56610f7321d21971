"""The Rollout tab's runner: the episode's instruction and variation up front, and the oracle
plan following the variation (labelled as the oracle plan)."""

from __future__ import annotations

import pytest

pytest.importorskip("mujoco")


@pytest.mark.parametrize("variation", [0, 1])
def test_a_rollout_shows_its_instruction_and_plans_for_its_variation(ws, variation):
    from dr_core.workbench.rollout import RolloutRunner

    job = RolloutRunner(ws).start("put_block_on_plate", 0, "recompose", max_steps=1, variation=variation)
    job.thread.join(timeout=120)
    assert job.variation == variation and job.plan_source == "oracle plan"
    block = job.instruction.split("put the ")[1].split(" on")[0].replace(" ", "_")
    assert f"**Instruction:** {job.instruction}" in job.header() and "**oracle plan**" in job.header()
    assert job.result is not None, job.error
    assert job.result.decisions[0].trace.plan[0] == f"Reach[{block}]"


def test_without_a_variation_the_seed_draws_it(ws):
    from dr_core.workbench.rollout import RolloutRunner

    for seed in (1, 2, 3):
        job = RolloutRunner(ws).start("put_block_on_plate", seed, "recompose", max_steps=1)
        job.thread.join(timeout=120)
        block = job.instruction.split("put the ")[1].split(" on")[0].replace(" ", "_")
        assert job.result.decisions[0].trace.plan[0] == f"Reach[{block}]"


# -- RLBench, Stop -------------------------------------------------------------------------------
import importlib.util  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
from pathlib import Path  # noqa: E402

_spec = importlib.util.spec_from_file_location(
    "_rlbench_standin_rollout", Path(__file__).resolve().parents[1] / "envs" / "test_rlbench_adapter.py"
)
_standin = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_standin)
fake_rlbench = _standin.fake_rlbench  # the stand-in rlbench package (a pytest fixture)


@pytest.fixture
def rlbench_env(fake_rlbench, monkeypatch):
    """The stand-in, with its mask handles named as a running CoppeliaSim would name them."""
    from dr_core.envs import rlbench_adapter

    names = {_standin.CUP_ID: "cup", _standin.ROBOT_ID: "Panda_link7"}
    monkeypatch.setattr(rlbench_adapter.HandleNames, "_pyrep_name", lambda self, h: names.get(int(h)))
    return fake_rlbench


def test_an_rlbench_rollout_runs_its_steps_without_a_mujoco_scene(ws, rlbench_env):
    from dr_core.workbench.rollout import RolloutRunner

    job = RolloutRunner(ws).start("close_jar", 0, "sa-icl", max_steps=2, env_backend="rlbench")
    job.thread.join(timeout=60)
    assert job.error == "" and job.result is not None, job.error  # was: 'RLBenchEnv' has no 'sim'
    assert len(job.steps) >= 1 and len(job.snapshots) == len(job.steps)
    steps = [c for c in rlbench_env if c[0] == "step"]
    assert len(steps) == len(job.steps)  # every recorded step went to RLBench
    assert job.recorder is None and job.playback is None  # nothing to mirror: no 3D playback
    assert ("shutdown",) in rlbench_env  # the episode thread shut the simulator down at the end


class CancellableLLM:
    """A 7B model that thinks until cancelled (what WorkerLLM.cancel does to its worker)."""

    def __new__(cls):
        from dr_core.llm.base import BaseClient
        from dr_core.llm.exceptions import LLMCancelledError

        class _Client(BaseClient):
            name = "slow"
            model = "thinking"

            def __init__(self):
                super().__init__()
                self.in_flight = threading.Event()
                self.cancelled = threading.Event()

            def _generate(self, messages, settings, constraint):
                self.in_flight.set()
                if self.cancelled.wait(timeout=60):
                    raise LLMCancelledError("slow (thinking): request cancelled")
                from dr_core.llm.base import Completion

                return Completion(text="[[60, 40, 30, 0, 36, 36, 1]]", model=self.model, backend=self.name)

            def cancel(self, thread: int | None = None) -> bool:
                running = self.in_flight.is_set() and not self.cancelled.is_set()
                self.cancelled.set()
                return running

        return _Client()


def test_stop_during_the_llm_decision_cancels_it_and_runs_no_action(ws):
    from dr_core.workbench.rollout import RolloutRunner

    llm = CancellableLLM()
    ws.use_llm(llm)
    runner = RolloutRunner(ws)
    job = runner.start("put_block_on_plate", 0, "sa-icl", max_steps=3)
    assert llm.in_flight.wait(timeout=60)
    said = runner.stop(job)
    assert said.startswith("stopping…") and "cancelled" in said and llm.cancelled.is_set()
    job.thread.join(timeout=30)
    assert not job.running and job.steps == []  # the decision's action never ran
    assert job.result.outcome == "stopped" and job.progress().startswith("STOPPED (stopped)")


def test_the_rollout_tab_runs_on_rlbench_through_gradio(ws, rlbench_env, monkeypatch):
    """The tab lists rlbench when it is importable, and a run there reports its steps."""
    import importlib.machinery
    import socket
    import time

    gradio_client = pytest.importorskip("gradio_client")
    monkeypatch.setattr(sys.modules["rlbench"], "__spec__", importlib.machinery.ModuleSpec("rlbench", None))
    from dr_core.workbench.rollout import RolloutRunner
    from ui.app import build_app, launch_kwargs
    from ui.context import UIContext

    ctx = UIContext(ws=ws, runner=RolloutRunner(ws, None))
    app = build_app(ctx)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    app.launch(
        server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True, **launch_kwargs(ctx)
    )
    try:
        c = gradio_client.Client(f"http://127.0.0.1:{port}/", verbose=False)
        c.predict("close_jar", 0, "sa-icl", 2, False, "rlbench", api_name="/start_rollout")
        deadline, progress = time.time() + 60, ""
        while time.time() < deadline:
            progress, steps, *_ = c.predict(api_name="/poll_rollout")
            if progress.startswith(("SUCCESS", "FAILED", "STOPPED", "error")):
                break
            time.sleep(0.3)
        assert progress.startswith(("SUCCESS", "FAILED")), progress
        assert len(steps["data"]) >= 1
    finally:
        app.close()


# -- the live view: the arm from the first frame, one status for page and view, Stop ------------
import re  # noqa: E402
import socket  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

TICK_SIM_S = 0.02  # one control tick of the suite (10 substeps of 2 ms)


@pytest.fixture
def viser_server():
    viser = pytest.importorskip("viser")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    srv = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    yield srv
    srv.stop()


def slow_ticks(ws, monkeypatch, tick_s: float, crawl_from: int | None = None, crawl_s: float = 0.3):
    """A busy machine: every control tick also takes ``tick_s`` of wall time, and ``crawl_s``
    from env step ``crawl_from`` on. Returns the event set once that step began."""
    crawling = threading.Event()
    make = ws.make_env

    def make_env(*args, **kwargs):
        env = make(*args, **kwargs)
        if hasattr(env, "controller"):

            def tick(*_):
                if crawl_from is not None and env.steps_taken >= crawl_from:
                    crawling.set()
                    time.sleep(crawl_s)
                else:
                    time.sleep(tick_s)

            env.controller.hooks.append(tick)
        return env

    monkeypatch.setattr(ws, "make_env", make_env)
    return crawling


def reset_poses(ws, job):
    env = ws.make_env(job.task, render=False)
    env.reset(seed=job.seed, variation=job.variation)
    m = env.sim.model
    poses = {
        m.body(b).name.replace("/", "_"): (env.sim.data.xpos[b].copy(), env.sim.data.xquat[b].copy())
        for b in range(m.nbody)
    }
    env.close()
    return poses


def test_the_view_shows_the_arm_at_its_start_pose_before_the_first_decision(ws, viser_server):
    from dr_core.workbench.rollout import RolloutRunner

    llm = CancellableLLM()
    ws.use_llm(llm)
    runner = RolloutRunner(ws, viser_server)
    job = runner.start("put_block_on_plate", 0, "sa-icl", max_steps=3)
    try:
        assert llm.in_flight.wait(timeout=60) and job.steps == []
        drawn, start = job._scene.body_poses(), reset_poses(ws, job)
        links = [n for n in drawn if "link" in n]
        assert len(links) >= 8
        for n in links:  # every link where the reset put it, not at the origin
            assert np.allclose(drawn[n][0], start[n][0], atol=1e-4), (n, drawn[n], start[n])
            assert np.allclose(drawn[n][1], start[n][1], atol=1e-4), (n, drawn[n], start[n])
        # The page's status and the view's overlay say the same: no step yet, deciding step 1.
        assert "step 0/3" in job.progress() and "sim: deciding step 1" in job.progress()
        assert "step 0/3" in runner.overlay_text and "sim: deciding step 1" in runner.overlay_text
    finally:
        runner.stop(job)
        job.thread.join(timeout=30)


def test_the_page_and_the_view_read_one_status_and_tell_a_slow_sim(ws, viser_server, monkeypatch):
    from dr_core.workbench.rollout import RolloutRunner

    tick_s = 0.05  # at most 0.4x real time
    slow_ticks(ws, monkeypatch, tick_s)
    runner = RolloutRunner(ws, viser_server)
    job = runner.start("put_block_on_plate", 0, "recompose", max_steps=2, speed=4.0)
    job.watch()
    seen = []
    while job.active:
        status = job.status()
        seen.append((status.text(), status.overlay()))
        time.sleep(0.05)
    job.thread.join(timeout=60)
    assert job.result is not None, job.error
    for page, view in seen:  # one reading, two texts: the same step, stage and speed
        for part in (re.search(r"step \d+/2", page), re.search(r"sim: \w+ step \d+", page)):
            assert part is None or part.group(0) in view, (page, view)
        factor = re.search(r"sim running at [\d.]+× real time", page)
        assert factor is None or factor.group(0) in view, (page, view)
    slow = [p for p, _ in seen if "sim running at" in p]
    assert slow, seen[-5:]
    factor = float(re.search(r"sim running at ([\d.]+)×", slow[-1]).group(1))
    assert 0 < factor <= TICK_SIM_S / tick_s + 0.01
    assert "sim ran at" in job.progress() and "sim ran at" in runner.overlay_text
    assert job.realtime() is not None and job.realtime() <= TICK_SIM_S / tick_s + 0.01


def test_stop_cuts_the_step_in_progress_and_the_stopped_run_is_recorded(ws, monkeypatch):
    from dr_core.rollout import RecordedTrajectory
    from dr_core.workbench.rollout import RolloutRunner

    crawling = slow_ticks(ws, monkeypatch, 0.0, crawl_from=2, crawl_s=0.3)
    runner = RolloutRunner(ws)
    job = runner.start("put_block_on_plate", 0, "recompose", max_steps=4)
    assert crawling.wait(timeout=120)
    assert runner.stop(job).startswith("stopping…")
    job.thread.join(timeout=60)
    assert not job.running
    assert job.result.outcome == "stopped" and len(job.steps) == 1, job.result.reason
    assert "during step 2" in job.result.reason
    meta = RecordedTrajectory.load(job.recording).meta
    assert (meta["verdict"], meta["steps"], meta["outcome"]) == ("STOPPED", 1, "stopped")
    assert job.recording.name in runner.recordings()


class QueuedLLM:
    """A shared model busy with another session's request: this one waits, then runs until
    cancelled; cancel() ends only a request in flight (as WorkerLLM's does)."""

    def __new__(cls):
        from dr_core.llm.base import BaseClient, Completion
        from dr_core.llm.exceptions import LLMCancelledError

        class _Client(BaseClient):
            name, model = "queued", "busy"

            def __init__(self):
                super().__init__()
                self.queued, self.free = threading.Event(), threading.Event()
                self.in_flight, self.cancelled = threading.Event(), threading.Event()

            def _generate(self, messages, settings, constraint):
                self.queued.set()
                self.free.wait(timeout=60)  # the other session's request ends
                self.in_flight.set()
                if self.cancelled.wait(timeout=60):
                    raise LLMCancelledError("queued (busy): request cancelled")
                return Completion(text="[[60, 40, 30, 0, 36, 36, 1]]", model=self.model, backend=self.name)

            def cancel(self, thread: int | None = None) -> bool:
                if not self.in_flight.is_set() or self.cancelled.is_set():
                    return False  # not sent yet: nothing to cancel
                self.cancelled.set()
                return True

        return _Client()


def test_stop_cancels_the_llm_request_the_episode_sends_after_it(ws):
    from dr_core.workbench.rollout import RolloutRunner

    llm = QueuedLLM()
    ws.use_llm(llm)
    runner = RolloutRunner(ws)
    job = runner.start("put_block_on_plate", 0, "sa-icl", max_steps=3)
    assert llm.queued.wait(timeout=60)
    said = runner.stop(job)  # the request waits for the model: nothing to cancel yet
    assert said.startswith("stopping…") and "cancelled" not in said
    llm.free.set()  # the model is free: the request goes out, after Stop
    job.thread.join(timeout=30)
    assert not job.running and llm.cancelled.is_set()  # cancelled, not answered 60 s later
    assert job.result.outcome == "stopped" and job.steps == []


def test_a_run_stopped_before_its_first_step_is_recorded(ws):
    from dr_core.rollout import RecordedTrajectory
    from dr_core.workbench.rollout import RolloutRunner

    llm = CancellableLLM()
    ws.use_llm(llm)
    runner = RolloutRunner(ws)
    job = runner.start("put_block_on_plate", 0, "sa-icl", max_steps=3)
    assert llm.in_flight.wait(timeout=60)
    runner.stop(job)
    job.thread.join(timeout=30)
    assert job.result.outcome == "stopped" and job.recording is not None
    rec = RecordedTrajectory.load(job.recording)
    assert (rec.meta["verdict"], rec.meta["steps"]) == ("STOPPED", 0) and len(rec) == 1  # the start pose
    assert runner.recordings() == [job.recording.name]


# -- the tab: the page's poll, the recorded-runs list, the 3D view's URL ----------------------
def test_a_poll_resends_the_camera_strip_only_when_the_step_changed(ws):
    pytest.importorskip("gradio")
    from dr_core.workbench.rollout import RolloutRunner
    from ui.context import UIContext
    from ui.tabs import rollout as tab

    ctx = UIContext(ws=ws, runner=RolloutRunner(ws))
    job = ctx.runner.start("put_block_on_plate", 0, "recompose", max_steps=2)
    job.thread.join(timeout=120)
    first = tab.poll(ctx, job, None)
    again = tab.poll(ctx, job, first[-1])
    assert first[0] == again[0] and first[0].startswith(("SUCCESS", "FAILED"))
    assert first[1] == again[1] and len(first[1]) == len(job.steps)  # the rows always come
    assert len(first[2]) == len(job.steps)  # the strip, once...
    skipped = tab.gr.skip()
    assert again[2] == skipped and again[4] == skipped  # ...then not again while nothing changed
    assert [c[0] for c in first[9].choices] == ctx.runner.recordings() == [job.recording.name]


def test_the_recorded_runs_list_selects_the_newest_on_a_fresh_page_and_this_pages_new_run(ws):
    pytest.importorskip("gradio")
    from dr_core.workbench.rollout import RolloutRunner
    from ui.context import UIContext
    from ui.tabs import rollout as tab

    ctx = UIContext(ws=ws, runner=RolloutRunner(ws))
    empty = tab.Shown()
    assert tab.recordings_update(ctx, empty, newest=True).choices == []  # none yet: an empty list
    assert tab.recordings_update(ctx, empty, newest=True) == tab.gr.skip()
    jobs = []
    for seed in (0, 1):
        jobs.append(ctx.runner.start("put_block_on_plate", seed, "recompose", max_steps=1))
        jobs[-1].thread.join(timeout=120)
    names = ctx.runner.recordings()
    assert len(names) == 2
    shown = tab.Shown()
    fresh = tab.recordings_update(ctx, shown, newest=True)
    assert fresh.value == names[0] and [c[0] for c in fresh.choices] == names
    assert tab.recordings_update(ctx, shown) == tab.gr.skip()  # unchanged: nothing sent
    mine = tab.recordings_update(ctx, shown, jobs[0])  # this page's run ended: select it, once
    assert mine.value == jobs[0].recording.name
    assert tab.recordings_update(ctx, shown, jobs[0]) == tab.gr.skip()


@pytest.mark.parametrize(
    "url",
    ['http://x/"><script>alert(1)</script>', "http://x/' onload='alert(1)", 'https://h:1/?a=<b>&c="d"'],
)
def test_the_3d_view_url_is_escaped_in_the_page(url):
    pytest.importorskip("gradio")
    from html.parser import HTMLParser

    from ui.tabs.rollout import iframe

    class Tags(HTMLParser):
        def __init__(self):
            super().__init__()
            self.tags: list[tuple[str, dict]] = []

        def handle_starttag(self, tag, attrs):
            self.tags.append((tag, dict(attrs)))

    parsed = Tags()
    parsed.feed(iframe(url))
    assert [t for t, _ in parsed.tags] == ["iframe", "p", "a"]  # no injected element
    frame, link = parsed.tags[0][1], parsed.tags[2][1]
    assert frame["src"] == url and link["href"] == url  # the URL whole, inside its attribute
    assert set(frame) == {"id", "src", "style", "title"} and set(link) == {"href", "target", "rel"}


@pytest.mark.parametrize(
    "url",
    [
        "javascript:alert(1)",
        "JavaScript:alert(1)",
        "data:text/html,<script>alert(1)</script>",
        "x",
        "http://",
    ],
)
def test_a_3d_view_url_that_is_not_http_is_refused_with_a_message(url):
    pytest.importorskip("gradio")
    from ui.tabs.rollout import iframe

    page = iframe(url)
    assert "<iframe" not in page and "<script>" not in page
    assert "must be an http:// or https:// address" in page


def test_the_status_tells_the_decoded_count_while_the_episode_decides():
    from dr_core.workbench.rollout_status import RolloutStatus

    base = dict(
        title="Run #1 (t, seed 0)",
        instruction="put it there",
        step=0,
        max_steps=3,
        stage="deciding",
        stage_step=1,
        predictor="icl/sa-icl",
        replay=False,
        playing=False,
        paused=False,
        speed=None,
        position_s=0.0,
        duration_s=None,
        realtime=None,
        stopping=False,
        outcome="",
        played_wall_s=None,
        recording="",
        error="",
        elapsed_s=3.0,
    )
    counted = RolloutStatus(**base, decoding="decoded 37 of at most 389 tokens")
    line = "sim: deciding step 1 (icl/sa-icl), decoded 37 of at most 389 tokens"
    assert line in counted.text() and line in counted.overlay()
    assert "decoded" not in RolloutStatus(**base).text()
