"""One typed run config: its tree, its round trip, overrides, presets and the errors that name
what is valid."""

from __future__ import annotations

import pytest

from dr_core.config import DRConfig, RetrievalConfig
from dr_core.exceptions import DRError
from dr_core.run_config import PRESETS, PredictorConfig, RunConfig, RunConfigError


def test_a_run_round_trips_through_a_dict():
    run = RunConfig(
        env="mujoco",
        library="/data/lib",
        planner="expert",
        predictor=PredictorConfig(kind="recompose", ablation="ddl", prompt_style="xicm"),
        llm={"backend": "openai", "model": "qwen", "base_url": "http://127.0.0.1:8000/v1"},
        encoder="none",
        codec={"rotation_rounding": "round"},
        value="5",
    ).override(predictor={"retrieval": {"k_sim": 5, "k_cov": 1}})
    d = run.to_dict()
    assert RunConfig.from_dict(d) == run and d["name"] == "recompose/ddl"
    assert d["predictor"]["retrieval"]["k_sim"] == 5 and d["codec"]["rotation_rounding"] == "round"
    d["llm"]["model"] = "other"  # the dict is a copy
    assert run.llm["model"] == "qwen"


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        ({"predictor": {"kind": "vla"}}, "unknown predictor 'vla'; valid: icl, recompose"),
        ({"predictor": {"ablation": "all"}}, "unknown ablation 'all'; valid: bs, ddl, cdl, sa-icl"),
        (
            {"predictor": {"colour": "red"}},
            "unknown predictor settings \\['colour'\\]; valid: kind, ablation",
        ),
        ({"planner": "oracle"}, "unknown planner 'oracle'; valid: llm, expert"),
        ({"env": "isaac"}, "unknown env 'isaac'; valid: mujoco, rlbench"),
        ({"predictor": {"prompt_style": "chat"}}, "valid: skill_augmented, xicm"),
        ({"codec": {"rotation_rounding": "ceil"}}, "floor, round"),
        ({"predictor": {"retrieval": {"k": 3}}}, "unknown retrieval settings \\['k'\\]; valid: alpha, lam"),
        ({"predictor": {"retrieval": {"k_sim": -1}}}, "k_sim must be an integer >= 0"),
        ({"encoder": ""}, "encoder must be a name"),
        ({"llm": {"backend": "gpt"}}, "unknown LLM backend 'gpt'"),
        ({"colour": "red"}, "unknown run settings \\['colour'\\]; valid: env, library, planner"),
    ],
)
def test_bad_settings_name_what_is_valid(bad, match):
    with pytest.raises(DRError, match=match):
        RunConfig.from_dict({**RunConfig().to_dict(), **bad})
    with pytest.raises(DRError, match=match):
        RunConfig().override(**bad)


def test_from_dict_refuses_a_non_mapping():
    with pytest.raises(RunConfigError, match="a mapping"):
        RunConfig.from_dict(["sa-icl"])  # type: ignore[arg-type]


def test_an_override_changes_only_what_it_names():
    base = RunConfig(encoder="none", predictor={"ablation": "cdl", "retrieval": {"alpha": 0.2}})
    run = base.override(predictor={"retrieval": {"k_cov": 0}})
    assert run.predictor.retrieval == RetrievalConfig(alpha=0.2, k_cov=0)
    assert (run.predictor.ablation, run.encoder, run.name) == ("cdl", "none", "cdl")
    assert base.predictor.retrieval.k_cov == 3  # frozen: the base is unchanged
    named = base.override(name="mine").override(predictor={"ablation": "bs"})
    assert named.name == "mine"  # a given name stays


def test_the_hyperparameters_file_maps_onto_the_tree():
    dr = DRConfig().with_overrides({"retrieval": {"k_sim": 7}, "codec": {"rotation_rounding": "round"}})
    run = RunConfig().with_dr_config(dr)
    assert run.predictor.retrieval.k_sim == 7 and run.codec.rotation_rounding == "round"
    assert run.dr_config == dr


def test_the_embedded_profile_is_a_preset():
    embedded = RunConfig.preset("embedded")
    assert embedded.predictor.prompt_style == "relative"
    assert (embedded.predictor.retrieval.k_sim, embedded.predictor.retrieval.k_cov) == (3, 1)
    assert RunConfig.preset("paper") == RunConfig() and set(PRESETS) == {"paper", "embedded"}
    with pytest.raises(RunConfigError, match="unknown preset 'tiny'; valid: paper, embedded"):
        RunConfig.preset("tiny")


def test_the_readme_example_builds_a_planner_and_a_predictor(monkeypatch, tmp_path):
    """The README's Python example runs as written, from a folder laid out as the repository
    (on a copy of the shipped library, which the example's encoder writes features into)."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    if not (root / "assets" / "library" / "library.db").exists():
        pytest.skip("no shipped library")
    pytest.importorskip("mujoco")
    text = (root / "README.md").read_text()
    section = text[text.index("### One run config") :]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    from dr_core.data.paths import copy_library

    copy_library(root / "assets" / "library", tmp_path / "assets" / "library")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(code, "README.md", "exec"), scope)
    try:
        assert scope["planner"].source == "expert" and scope["predictor"].name == "icl/cdl"
    finally:
        scope["ws"].close()
