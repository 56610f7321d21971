"""The table's arithmetic, its layout and the published reference data."""

from __future__ import annotations

import pytest

from dr_core.envs import task_names
from dr_core.evaluation import EpisodeRow, summarize, to_markdown
from dr_core.evaluation.reference import (
    DIFFERENT_BENCHMARK,
    abbreviation,
    is_agnostos_run,
    reference_grid,
    reference_results,
)

L2_TASK = task_names("unseen_l2")[0]  # a Level-2 task of the registry


def rows(method, task, seed, successes):
    return [
        EpisodeRow(
            method=method,
            task=task,
            episode=i,
            seed=seed,
            env_seed=i,
            variation=0,
            success=s,
            outcome="success" if s else "step_limit",
            reason="",
            steps=1,
            wall_s=0.0,
            trace={},
        )
        for i, s in enumerate(successes)
    ]


def test_means_over_episodes_then_std_over_seeds():
    data = (
        rows("m", "close_drawer", 0, [1, 1, 0, 0])  # L1: 50 %
        + rows("m", "close_drawer", 1, [1, 1, 1, 1])  # 100 %
        + rows("m", L2_TASK, 0, [0, 0, 0, 0])  # L2: 0 %
        + rows("m", L2_TASK, 1, [1, 0, 0, 0])  # 25 %
    )
    s = summarize(data, ("close_drawer", L2_TASK), ["m"], seeds=2)["m"]
    assert s["tasks"]["close_drawer"] == {"mean": 75.0, "std": 25.0, "per_seed": [50.0, 100.0], "episodes": 8}
    assert s["level1"]["mean"] == 75.0 and s["level2"]["mean"] == 12.5 and s["level2"]["std"] == 12.5
    # Overall: per seed the mean over tasks (25 %, 62.5 %), then mean and std over seeds.
    assert s["overall"]["mean"] == pytest.approx(43.75) and s["overall"]["std"] == pytest.approx(18.75)
    assert s["outcomes"] == {"success": 7, "step_limit": 9}


def test_markdown_is_laid_out_like_the_paper():
    data = rows("m", "close_drawer", 0, [1, 0]) + rows("m", L2_TASK, 0, [1, 1])
    report = {
        "tasks": [{"name": "close_drawer", "level": 1}, {"name": L2_TASK, "level": 2}],
        "methods": [{"name": "m", "value": "m"}],
        "results": summarize(data, ("close_drawer", L2_TASK), ["m"], seeds=1),
        "config": {"grid": "components", "seeds": 1, "episodes": 2, "max_steps": None,
                   "run": {"predictor": {"kind": "recompose"}, "planner": "expert", "env": "mujoco"}},
        "config_hash": "abc",
        "code_version": "0.1.0",
        "episodes_expected_per_method": 4,
        "episodes_stored": {"m": 4},
        "harness_errors": 0,
        "benchmark_note": DIFFERENT_BENCHMARK,
        "reference": [],
    }  # fmt: skip
    md = to_markdown(report)
    from dr_core.evaluation.reference import abbreviation

    assert f"| Method | Plan | close_drawer | L-1 | {abbreviation(L2_TASK)} | L-2 | All |" in md
    assert "| m | **oracle plan** | 50.0 | 50.0 ± 0.0 | 100.0 | 100.0 ± 0.0 | 75.0 ± 0.0 |" in md
    assert "different benchmark" in md and "bs: 26.9 / 14.8 / 21.6" in md
    report["episodes_stored"] = {"m": 3}
    assert "**Partial run**: m 3/4 episodes stored; `dr eval --resume` finishes it." in to_markdown(report)


def test_reference_numbers_agree_with_the_published_averages():
    refs = {r.method: r for r in reference_results()}
    assert refs["D&R (Qwen2.5-7B)"].overall == (26.4, 1.3) and refs["X-ICM (72B)"].level1[0] == 37.6
    from dr_core.envs.agnostos import AGNOSTOS_UNSEEN_L1, AGNOSTOS_UNSEEN_L2

    for name in ("X-ICM (7B)", "D&R (Qwen2.5-7B)"):
        r = refs[name]
        assert set(r.tasks) == set(AGNOSTOS_UNSEEN_L1) | set(AGNOSTOS_UNSEEN_L2)
        l1 = sum(r.tasks[t] for t in AGNOSTOS_UNSEEN_L1) / 13
        assert abs(l1 - r.level1[0]) < 0.2, name  # the per-task row reproduces the L-1 mean
    assert is_agnostos_run(["close_fridge", "lamp_on"]) and not is_agnostos_run(["close_drawer"])
    assert abbreviation("take_usb_out_of_computer") == "USB"
    assert reference_grid("coverage")["3"] == (32.5, 18.5, 26.4)
    with pytest.raises(Exception, match="no published numbers for grid 'x'; valid: components"):
        reference_grid("x")


def test_png_export_does_not_print_kaleidos_ignored_pipe_errors(caplog):
    """choreographer logs a traceback for a Chromium message it then ignores; not for our users."""
    import logging

    from dr_core.evaluation.report import quiet_image_export

    pipe = logging.getLogger("choreographer.channels.pipe")
    caplog.set_level(logging.DEBUG)
    with quiet_image_export():
        try:
            raise ValueError("bad json")
        except ValueError:
            pipe.exception("JSONError decoding message. Ignoring")
    assert not [r for r in caplog.records if r.name.startswith("choreographer")]
    pipe.error("after the export")  # levels are restored afterwards
    assert [r.message for r in caplog.records if r.name.startswith("choreographer")] == ["after the export"]
