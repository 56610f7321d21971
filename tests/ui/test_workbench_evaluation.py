"""The Evaluation tab's logic on a real (tiny) `dr eval` run."""

from __future__ import annotations

import pytest

from dr_core.exceptions import DRError
from dr_core.workbench import evaluation as wb

pytest.importorskip("mujoco")


@pytest.fixture
def run_dir(library_dir, tmp_path):
    from dr_core.evaluation import EvalConfig, run_evaluation

    cfg = EvalConfig(
        library=str(library_dir),
        tasks=("close_drawer",),
        seeds=1,
        episodes=1,
        max_steps=2,
        predictor="recompose",
        planner="expert",
        encoder="none",
    )
    out = tmp_path / "runs" / "tiny"
    run_evaluation(cfg, out, progress=False)
    return out


def test_runs_table_figure_and_trace(run_dir):
    assert wb.list_runs(run_dir.parent) == [str(run_dir)]
    table, fig, rows = wb.run_view(str(run_dir))
    assert "close_drawer" in table and fig.data and rows and rows[0][1] == "close_drawer"
    method, task, episode, seed = rows[0][:4]
    trace = wb.episode_trace(str(run_dir), method, task, episode, seed)
    plan, ranking, prompt, reply, steps = wb.trace_views(trace)
    assert plan and ranking and 1 <= len(steps) <= 2
    assert prompt == "(this predictor builds no prompt)"  # the recomposer has no LLM


def test_not_a_run(tmp_path):
    assert wb.list_runs(tmp_path / "nothing") == []
    with pytest.raises(DRError, match="not an evaluation run"):
        wb.run_view(str(tmp_path))


def test_the_empty_tab_hint_is_the_quick_run_command(tmp_path, library_dir):
    """The hint's shell command, with its line continuations, is exactly the quick run's."""
    import shlex

    hint = wb.quick_run_hint(tmp_path / "runs", library_dir)
    assert "No evaluation runs" in hint
    cmd = hint.split("```\n")[1].split("\n```")[0].replace(" \\\n", " ")
    args = shlex.split(cmd)
    assert args[0] == "dr" and args[1:] == wb.quick_run_args(tmp_path / "runs", library_dir)
    assert args[-1] == str((tmp_path / "runs" / wb.QUICK_RUN).resolve())
    assert "--library" in args and "--resume" in args  # a rerun continues instead of failing
    from dr_core.cli import build_parser

    build_parser().parse_args(args[1:])  # every flag is one `dr eval` has
