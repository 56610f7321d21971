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
