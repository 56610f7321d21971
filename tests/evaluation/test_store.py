"""The run database: create, resume, refuse a mismatched config, retry harness errors."""

from __future__ import annotations

from dataclasses import replace

import pytest

from dr_core.evaluation import EpisodeRow, EvalConfig, EvalError, RunStore, code_version, record_path
from dr_core.evaluation.store import HARNESS_ERROR
from dr_core.run_config import RunConfig


def row(method="bs", task="close_drawer", episode=0, seed=0, outcome="success"):
    return EpisodeRow(
        method=method,
        task=task,
        episode=episode,
        seed=seed,
        env_seed=10_000 + episode,
        variation=0,
        success=outcome == "success",
        outcome=outcome,
        reason="because",
        steps=3,
        wall_s=0.5,
        trace={"steps": [1, 2, 3]},
    )


@pytest.fixture
def config():
    return EvalConfig(run=RunConfig(library="lib", predictor={"kind": "recompose"}), tasks=("close_drawer",))


def test_rows_are_stored_with_config_hash_and_code_version(tmp_path, config):
    with RunStore.create(tmp_path, config, [{"name": "bs"}]) as store:
        store.add(row())
        store.add(row(episode=1, outcome="step_limit"))
    with RunStore.open(tmp_path) as store:
        info = store.info()
        assert info["config_hash"] == config.config_hash()
        assert info["code_version"] == code_version() and info["code_version"].startswith("0.")
        assert store.config() == config
        assert [(r.episode, r.success) for r in store.rows()] == [(0, True), (1, False)]
        assert store.trace("bs", "close_drawer", 0, 0) == {"steps": [1, 2, 3]}
        with pytest.raises(EvalError, match="no episode bs/close_drawer/7/seed 0 .* methods: bs"):
            store.trace("bs", "close_drawer", 7, 0)


def test_resume_rules(tmp_path, config):
    with RunStore.create(tmp_path, config, []) as store:
        store.add(row())
        store.add(row(episode=1, outcome=HARNESS_ERROR))
    with pytest.raises(EvalError, match="already holds 2 finished episode\\(s\\) .* pass --resume"):
        RunStore.create(tmp_path, config, [])
    with pytest.raises(EvalError, match="holds a run with other settings \\(differ: seeds\\)"):
        RunStore.create(tmp_path, replace(config, seeds=1), [], resume=True)
    with RunStore.create(tmp_path, config, [], resume=True) as store:
        assert store.finished() == {("bs", "close_drawer", 0, 0)}  # the harness error is retried
        store.add(row(episode=1))
        assert len(store.finished()) == 2 and store.count() == 2


def test_open_names_what_a_run_directory_is(tmp_path):
    with pytest.raises(EvalError, match="is not a run directory \\(no run.db\\); start one with `dr eval"):
        RunStore.open(tmp_path)


def test_record_paths_are_per_episode(tmp_path):
    a = record_path(tmp_path, "llm=openai:Qwen/7B", "close_drawer", 3, 1)
    assert a.name == "003-s1.jsonl" and a.parent.parent.name == "llm-openai_Qwen_7B"
    assert a != record_path(tmp_path, "llm=openai:Qwen/7B", "close_drawer", 3, 2)
