"""`dr eval` on RLBench: the AGNOSTOS task lists through the RLBench adapter, with the same
protocol code (test episodes, grid, runner, store, report), against the stand-in rlbench
package of tests/envs."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from dr_core.evaluation import EvalConfig, run_evaluation
from dr_core.evaluation.exceptions import EvalError
from dr_core.evaluation.protocol import resolve_tasks
from dr_core.evaluation.report import to_markdown, write_report
from dr_core.llm import BaseClient, Completion
from dr_core.run_config import RunConfig

_spec = importlib.util.spec_from_file_location(
    "_rlbench_standin", Path(__file__).resolve().parents[1] / "envs" / "test_rlbench_adapter.py"
)
_standin = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_standin)
fake_rlbench = _standin.fake_rlbench  # the stand-in rlbench package (a pytest fixture)


class CupPlanner(BaseClient):
    name, model = "scripted", "planner"

    def __init__(self):
        super().__init__()
        self.instructions = []

    def _generate(self, messages, settings, constraint):
        self.instructions.append(messages[-1].content.splitlines()[0])
        return Completion(text="Reach[cup], Grasp[cup]", model=self.model, backend=self.name)


def test_agnostos_task_lists_resolve_for_rlbench():
    from dr_core.envs.agnostos import AGNOSTOS_UNSEEN_L1, AGNOSTOS_UNSEEN_L2

    assert resolve_tasks("unseen", "rlbench") == AGNOSTOS_UNSEEN_L1 + AGNOSTOS_UNSEEN_L2
    assert resolve_tasks("unseen_l2", "rlbench") == AGNOSTOS_UNSEEN_L2
    assert resolve_tasks("lamp_on,close_jar", "rlbench") == ("lamp_on", "close_jar")
    with pytest.raises(EvalError, match="AGNOSTOS"):
        resolve_tasks("close_drawr", "rlbench")


def test_dr_eval_runs_the_agnostos_protocol_on_the_rlbench_adapter(
    fake_rlbench, shipped_copy, tmp_path, monkeypatch
):
    from dr_core.envs import rlbench_adapter

    # The stand-in's tasks: an unseen AGNOSTOS task besides its own; its mask handles named as a
    # running CoppeliaSim would name them.
    monkeypatch.setattr(sys.modules["rlbench.tasks"], "LampOn", type("LampOn", (), {}), raising=False)
    names = {_standin.CUP_ID: "cup", _standin.ROBOT_ID: "Panda_link7"}
    monkeypatch.setattr(rlbench_adapter.HandleNames, "_pyrep_name", lambda self, h: names.get(int(h)))
    cfg = EvalConfig(
        run=RunConfig(
            library=str(shipped_copy), env="rlbench", encoder="none", predictor={"kind": "recompose"}
        ),
        tasks="lamp_on",
        seeds=2,
        episodes=2,
        max_steps=3,
        grid="components",
        grid_values=("cdl",),
    )
    llm = CupPlanner()
    out = run_evaluation(cfg, tmp_path / "run", llm=llm, progress=False)
    assert out.total == out.done == 4 and out.harness_errors == 0, out
    report = write_report(tmp_path / "run", figures=False)
    assert report["tasks"] == [{"name": "lamp_on", "level": 1}]
    assert [m["name"] for m in report["methods"]] == ["recompose/cdl"]  # no expert labels: no oracle row
    assert report["benchmark_note"] is None  # an AGNOSTOS run: the published numbers are comparable
    md = to_markdown(report)
    assert "env `rlbench`" in md and "(published)" in md
    # the same protocol: episodes reset from their stored seeds, the planner saw the scene's cup
    calls = [c[0] for c in fake_rlbench]
    assert calls.count("launch") >= 1 and "step" in calls and "shutdown" in calls
    assert any("Instruction: close the jar" in i for i in llm.instructions)
    assert "jittered" not in report["seed_variation"]  # RLBench scenes cannot be jittered
