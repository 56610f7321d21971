"""EvalConfig validation and the stored, replayed test episodes."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from dr_core.evaluation import EvalConfig, EvalError, load_or_draw_test_episodes, resolve_tasks
from dr_core.evaluation.protocol import episodes_path
from dr_core.exceptions import DRError
from dr_core.run_config import RunConfig


def test_resolve_tasks_takes_splits_and_names():
    from dr_core.envs import task_names

    assert resolve_tasks("unseen") == tuple(task_names("unseen"))
    assert resolve_tasks("unseen_l2,close_drawer")[-1] == "close_drawer"
    assert resolve_tasks("close_drawer, close_drawer") == ("close_drawer",)
    with pytest.raises(EvalError, match="unknown task or split 'nope'; splits: seen, unseen"):
        resolve_tasks("nope")
    with pytest.raises(EvalError, match="no tasks given"):
        resolve_tasks(" , ")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"grid": "big"}, "unknown grid 'big'; valid: components, demos, coverage, kcov, encoder, llm"),
        ({"predictor": "vla"}, "unknown predictor 'vla'; valid: icl, recompose"),
        ({"planner": "oracle"}, "unknown planner 'oracle'; valid: llm, expert"),
        ({"seeds": 0}, "seeds must be an integer >= 1, got 0"),
        ({"episodes": -2}, "episodes must be an integer >= 1"),
        ({"max_steps": 0}, "max_steps must be an integer >= 1"),
        ({"ablation": "xx"}, "unknown ablation 'xx'; valid: bs, ddl, cdl, sa-icl"),
        ({"llm": {"backend": "gpt9"}}, "unknown LLM backend 'gpt9'; valid: embedded"),
        ({"llm": {"backend": "embedded", "record_path": "x"}}, "the run directory records"),
        ({"dr": {"retrieval": {"k_sim": -1}}}, "k_sim must be an integer >= 0"),
    ],
)
def test_bad_settings_name_what_is_valid(change, message):
    base = {"library": "lib", "tasks": ("close_drawer",)}
    with pytest.raises(DRError, match=message.replace("(", r"\(").replace(")", r"\)")):
        EvalConfig.from_dict({**base, **change})


def test_config_round_trips_and_hash_tracks_settings():
    a = EvalConfig(run=RunConfig(library="lib", predictor={"kind": "recompose"}), tasks=("unseen_l1",))
    b = EvalConfig.from_dict(json.loads(json.dumps(a.to_dict())))
    assert a == b and a.config_hash() == b.config_hash()
    assert replace(a, seeds=2).config_hash() != a.config_hash()
    with pytest.raises(EvalError, match="unknown eval settings \\['colour'\\]; valid: episode_seed_base"):
        EvalConfig.from_dict({**a.to_dict(), "colour": 1})


def test_test_episodes_are_stored_once_and_replay_the_same_scene(tmp_path, recompose_config):
    from dr_core.envs import make_env

    cfg = replace(recompose_config, tasks=("close_drawer",), episodes=2)
    eps = load_or_draw_test_episodes(tmp_path, cfg)["close_drawer"]
    assert [e.env_seed for e in eps] == [10_000, 10_001]
    path = episodes_path(tmp_path, "close_drawer")
    stamp = path.stat().st_mtime_ns
    again = load_or_draw_test_episodes(tmp_path, cfg)["close_drawer"]
    assert path.stat().st_mtime_ns == stamp  # read, not drawn again
    assert [e.state for e in again] == [json.loads(json.dumps(e.state)) for e in eps]
    env = make_env("close_drawer", render=False)
    try:
        _, fresh = env.reset(seed=eps[1].env_seed)
        env.reset(seed=123)  # another scene in between
        _, replayed = env.reset(state=again[1].state)
    finally:
        env.close()
    for name, state in fresh.objects.items():
        assert np.allclose(state.position, replayed.objects[name].position, atol=1e-9)
    with pytest.raises(EvalError, match="holds 2 episodes from seed base 10000; this run needs 3"):
        load_or_draw_test_episodes(tmp_path, replace(cfg, episodes=3))


def test_the_embedded_runtime_is_resolved_into_the_config_hash():
    import importlib.util

    from dr_core.evaluation.protocol import EvalConfig

    c = EvalConfig(run=RunConfig(library="lib"), tasks=("close_drawer",))
    expected = "llama-cpp" if importlib.util.find_spec("llama_cpp") else "transformers"
    assert c.run.llm == {"backend": "embedded", "runtime": expected}
    t = EvalConfig(
        run=RunConfig(library="lib", llm={"backend": "embedded", "runtime": "transformers"}),
        tasks=("close_drawer",),
    )
    assert t.config_hash() != c.config_hash() or expected == "transformers"


def test_a_run_directory_stored_flat_reads_into_the_run_tree():
    """A config stored before the run settings were one tree still reads (resume, report)."""
    flat = {
        "library": "lib", "tasks": ["close_drawer"], "predictor": "recompose", "planner": "expert",
        "ablation": "ddl", "encoder": "none", "llm": {"backend": "embedded", "model": "untuned"},
        "dr": {"retrieval": {"k_sim": 5}, "codec": {"rotation_rounding": "round"}}, "env": "mujoco",
        "prompt_style": None, "seeds": 2,
    }  # fmt: skip
    c = EvalConfig.from_dict(flat)
    assert (c.run.predictor.kind, c.run.predictor.ablation, c.run.planner) == ("recompose", "ddl", "expert")
    assert (c.run.predictor.retrieval.k_sim, c.run.codec.rotation_rounding, c.seeds) == (5, "round", 2)
    assert EvalConfig.from_dict(c.to_dict()) == c
