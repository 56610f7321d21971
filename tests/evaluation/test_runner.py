"""Running a grid: in process, resumed after a stop, across processes, from recorded replies."""

from __future__ import annotations

import shutil
from dataclasses import replace

import pytest

from dr_core.envs import task_names  # noqa: E402
from dr_core.evaluation import EvalError, RunStore, build_report, run_evaluation

L2_TASK = task_names("unseen_l2")[0]  # a Level-2 task of the registry


def table(run_dir):
    """What a report's numbers are made of: per method, task, episode, seed the outcome."""
    with RunStore.open(run_dir) as store:
        return sorted(
            (r.method, r.task, r.episode, r.seed, r.success, r.outcome, r.steps) for r in store.rows()
        )


def test_a_stopped_run_resumes_and_skips_finished_episodes(tmp_path, recompose_config):
    run = tmp_path / "run"
    first = run_evaluation(recompose_config, run, limit=5, progress=False)
    assert (first.done, first.skipped, first.remaining, first.total) == (5, 0, 7, 12)
    with pytest.raises(EvalError, match="pass --resume"):
        run_evaluation(recompose_config, run, progress=False)
    rest = run_evaluation(recompose_config, run, resume=True, progress=False)
    assert (rest.done, rest.skipped, rest.remaining) == (7, 5, 0)
    again = run_evaluation(recompose_config, run, resume=True, progress=False)
    assert again.done == 0 and again.skipped == 12
    report = build_report(run)
    assert report["episodes_stored"] == dict.fromkeys(["recompose/bs", "recompose/ddl", "recompose/cdl"], 4)
    with RunStore.open(run) as store:
        trace = store.trace("recompose/cdl", "close_drawer", 0, 1)
    assert trace["task"] == "close_drawer" and trace["seed"] == 10_000 and trace["steps"]
    assert trace["decisions"][0]["retrieval"]["selection"] == "dual"
    # Every method saw the same scenes: the stored initial states.
    assert (run / "episodes" / "close_drawer.json").exists()


def test_worker_processes_give_the_same_table(tmp_path, recompose_config):
    cfg = replace(recompose_config, tasks=("close_drawer",))
    run_evaluation(cfg, tmp_path / "one", progress=False)
    out = run_evaluation(cfg, tmp_path / "two", workers=2, progress=False)
    assert out.done == 6 and out.harness_errors == 0
    assert table(tmp_path / "one") == table(tmp_path / "two")


def test_recorded_replies_reproduce_the_table(tmp_path, shipped_copy, hashed_llm, recompose_config):
    cfg = replace(
        recompose_config,
        tasks=(L2_TASK,),
        seeds=1,
        episodes=1,
        max_steps=3,
        grid_values=("bs", "sa-icl"),
        # The untuned model: no extra row for it.
        run=recompose_config.run.override(
            predictor={"kind": "icl"}, llm={"backend": "embedded", "model": "untuned"}
        ),
    )
    llm = hashed_llm()
    run_evaluation(cfg, tmp_path / "a", llm=llm, progress=False)
    assert llm.calls >= 2
    replies = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a" / "llm").rglob("*.jsonl"))
    assert [str(p) for p in replies] == [f"llm/bs/{L2_TASK}/000-s0.jsonl",
                                         f"llm/sa-icl/{L2_TASK}/000-s0.jsonl"]  # fmt: skip
    shutil.copytree(tmp_path / "a" / "llm", tmp_path / "b" / "llm")
    silent = hashed_llm(fail=True)
    run_evaluation(cfg, tmp_path / "b", llm=silent, record_mode="replay", progress=False)
    assert silent.calls == 0
    assert table(tmp_path / "a") == table(tmp_path / "b")
    ra, rb = build_report(tmp_path / "a"), build_report(tmp_path / "b")
    assert ra["results"] == rb["results"] and ra["config_hash"] == rb["config_hash"]
    with RunStore.open(tmp_path / "b") as store:
        d = store.trace("sa-icl", L2_TASK, 0, 0)["decisions"][0]
    # The embedded model's profile: the relative prompt (and 3 + 1 demos).
    assert d["llm"]["replayed"] is True and d["prompt"]["style"] == "relative"
    assert d["demos_in_prompt"] <= 4


def test_a_crash_inside_an_episode_is_kept_and_retried(tmp_path, hashed_llm, recompose_config):
    class Broken(hashed_llm):
        def _generate(self, messages, settings, constraint):
            raise RuntimeError("backend exploded")

    untuned = recompose_config.run.override(
        predictor={"kind": "icl"}, llm={"backend": "embedded", "model": "untuned"}
    )
    cfg = replace(
        recompose_config, run=untuned, tasks=("close_drawer",), seeds=1, episodes=1, grid_values=("sa-icl",)
    )
    out = run_evaluation(cfg, tmp_path, llm=Broken(), progress=False)
    assert out.harness_errors == 1
    with RunStore.open(tmp_path) as store:
        (r,) = store.rows(with_trace=True)
    assert r.outcome == "harness_error" and "RuntimeError: backend exploded" in r.reason
    assert "Traceback" in r.trace["traceback"]
    again = run_evaluation(cfg, tmp_path, llm=hashed_llm(), resume=True, progress=False)
    assert again.done == 1 and again.harness_errors == 0


def test_bad_run_options(tmp_path, recompose_config, hashed_llm):
    with pytest.raises(EvalError, match="workers must be an integer >= 1, got 0"):
        run_evaluation(recompose_config, tmp_path, workers=0)
    with pytest.raises(EvalError, match="record mode must be one of auto, record, replay"):
        run_evaluation(recompose_config, tmp_path, record_mode="sometimes")
    with pytest.raises(EvalError, match="runs in this process only"):
        run_evaluation(recompose_config, tmp_path, workers=2, llm=hashed_llm())


def test_an_interrupted_run_keeps_every_finished_episode(tmp_path, recompose_config):
    cfg = replace(recompose_config, tasks=("close_drawer",))
    seen = []

    def stop_after_two(row):
        seen.append(row.key)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_evaluation(cfg, tmp_path, on_row=stop_after_two, progress=False)
    with RunStore.open(tmp_path) as store:
        assert store.finished() == set(seen)
    rest = run_evaluation(cfg, tmp_path, resume=True, progress=False)
    assert (rest.skipped, rest.done) == (2, 4)


def test_a_missing_library_fails_before_the_run_dir_exists(tmp_path, recompose_config):
    with pytest.raises(Exception, match="no library at"):
        run_evaluation(
            replace(recompose_config, run=recompose_config.run.override(library=str(tmp_path / "none"))),
            tmp_path / "run",
        )
    assert not (tmp_path / "run").exists()


def test_units_go_scene_by_scene_with_each_methods_seeds_in_a_row(recompose_config):
    from dr_core.evaluation.grids import make_grid
    from dr_core.evaluation.runner import scene_groups, work_units

    units = work_units(recompose_config, make_grid(recompose_config))
    assert [(u.method, u.seed) for u in units[:4]] == [
        ("recompose/bs", 0),
        ("recompose/bs", 1),
        ("recompose/ddl", 0),
        ("recompose/ddl", 1),
    ]  # the same prompt under every seed, back to back: a local LLM evaluates it once
    groups = scene_groups(units)
    assert [len(g) for g in groups] == [6, 6]  # 3 methods x 2 seeds per scene
    assert {(u.task, u.episode) for u in groups[0]} == {("close_drawer", 0)}
    assert [u for g in groups for u in g] == units


def test_workers_share_the_cores(monkeypatch):
    import os

    from dr_core.evaluation.runner import threads_per_worker

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    assert [threads_per_worker(w) for w in (1, 2, 3, 8)] == [4, 2, 1, 1]
