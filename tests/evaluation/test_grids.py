"""The named grids and the predictors they build."""

from __future__ import annotations

from dataclasses import replace

import pytest

from dr_core.evaluation import EvalConfig, make_grid
from dr_core.methods import build_planner, build_predictor
from dr_core.run_config import RunConfig, RunConfigError


def cfg(**kw):
    """An eval config of flat settings (the run's and the protocol's, as ``dr eval``'s flags)."""
    return EvalConfig.from_dict({"library": "lib", "tasks": ("close_drawer",), **kw})


def test_component_grid_follows_the_paper():
    # The LLM planner's grid ends with its fullest method on the oracle plan, a row of its own.
    untuned = {"backend": "embedded", "model": "untuned"}
    paper = ["bs", "ddl", "cdl", "sa-icl"]
    assert [m.name for m in make_grid(cfg(llm=untuned))] == [*paper, "sa-icl (oracle plan)"]
    assert [m.name for m in make_grid(cfg(llm=untuned, oracle_row=False))] == paper
    # The default, the tuned embedded model (shipped), adds a row for the untuned one.
    from dr_core.llm.adapters import shipped_adapter_dir

    extra = ["sa-icl (untuned)"] if shipped_adapter_dir() is not None else []
    assert [m.name for m in make_grid(cfg(oracle_row=False))] == [*paper, *extra]
    # The recomposer has no prompt, so skill labels cannot be switched off: it stops at cdl.
    rec = make_grid(cfg(predictor="recompose", planner="expert"))
    assert [m.name for m in rec] == ["recompose/bs", "recompose/ddl", "recompose/cdl"]


def test_demo_and_coverage_grids_split_k_sim_and_k_cov():
    demos = make_grid(cfg(grid="demos", oracle_row=False))
    assert [(m.predictor.retrieval.k_sim, m.predictor.retrieval.k_cov) for m in demos] == [
        (0, 0),
        (2, 3),
        (7, 3),
        (12, 3),
        (17, 3),
    ]
    cov = make_grid(cfg(grid="coverage", oracle_row=False))
    assert [(m.predictor.retrieval.k_sim, m.predictor.retrieval.k_cov) for m in cov] == [
        (20 - k, k) for k in range(5)
    ]
    # The paper's k_cov sweep holds k_sim where the run has it: 17, or --k-sim's value.
    kcov = make_grid(cfg(grid="kcov", oracle_row=False))
    assert [(m.predictor.retrieval.k_sim, m.predictor.retrieval.k_cov) for m in kcov] == [
        (17, k) for k in range(5)
    ]
    assert [m.name for m in kcov][:2] == ["k_cov=0, k_sim=17", "k_cov=1, k_sim=17"]
    base = cfg(grid="kcov", oracle_row=False)
    held = make_grid(replace(base, run=base.run.override(predictor={"retrieval": {"k_sim": 3}})))
    assert {m.predictor.retrieval.k_sim for m in held} == {3}
    assert [m.encoder for m in make_grid(cfg(grid="encoder", oracle_row=False))] == [
        "efficientnet-lite0",
        "none",
    ]
    llms = make_grid(
        cfg(grid="llm", grid_values=("embedded", "openai:Qwen/Qwen2.5-7B-Instruct"), oracle_row=False)
    )
    assert llms[1].llm == {"backend": "openai", "model": "Qwen/Qwen2.5-7B-Instruct"}


@pytest.mark.parametrize(
    ("grid", "values", "message"),
    [
        ("components", ("bs", "full"), "grid 'components' takes bs, ddl, cdl, sa-icl, got 'full'"),
        ("demos", ("five",), "grid 'demos' takes integers 0..100, got 'five'"),
        ("coverage", ("21",), "grid 'coverage' takes integers 0..20, got '21'"),
        ("kcov", ("-1",), "grid 'kcov' takes integers 0..20, got '-1'"),
        ("llm", ("gpt9",), "unknown LLM backend 'gpt9'"),
        ("demos", ("5", "5"), "grid values repeat"),
    ],
)
def test_bad_grid_values(grid, values, message):
    with pytest.raises(Exception, match=message):
        make_grid(cfg(grid=grid, grid_values=values))


LIBS = ("dynamic", "coverage")


def _query(ws, task="close_drawer"):
    from dr_core.recompose.predictors import PredictorQuery

    env = ws.make_env(task, render=False)
    try:
        descriptions, obs = env.reset(seed=10_000)
    finally:
        env.close()
    return PredictorQuery(instruction=descriptions[0], observation=obs, task=env.task)


def test_zero_demos_is_a_zero_shot_prompt(shipped_copy, hashed_llm):
    from dr_core.run_config import RunConfig
    from dr_core.workspace import Workspace

    c = cfg(grid="demos", library=str(shipped_copy))
    zero = make_grid(c)[0]
    ws = Workspace(shipped_copy, zero.override(encoder="none", planner="expert"))
    llm = hashed_llm()
    ws.use_llm(llm)
    planner = build_planner(RunConfig(planner="expert"), ws, task="close_drawer", seed=10_000)
    d = build_predictor(zero, ws, planner, seed=0).predict(_query(ws))
    sections = [s["kind"] for s in d.trace.prompt["sections"]]
    assert sections == ["system", "query"] and d.ok and llm.calls == 1


def test_recomposer_component_switches_change_the_demo_selection(shipped_copy):
    from dr_core.run_config import RunConfig
    from dr_core.workspace import Workspace

    c = cfg(predictor="recompose", library=str(shipped_copy))
    ws = Workspace(shipped_copy, RunConfig(encoder="none", planner="expert").with_dr_config(c.dr_config))
    planner = build_planner(RunConfig(planner="expert"), ws, task="close_drawer", seed=10_000)
    q = _query(ws)
    sel = {}
    for m in make_grid(c):
        r = build_predictor(m, ws, planner, seed=0).predict(q).trace.retrieval
        assert r["selection"] == {"bs": "random", "ddl": "dynamic", "cdl": "dual"}[m.predictor.ablation]
        sel[m.predictor.ablation] = tuple(
            [d["demo_id"] for d in r["demos"] if d["library"] == k] for k in LIBS
        )
    assert len(sel["bs"][0]) == 20 and sel["bs"][1] == []
    assert len(sel["ddl"][0]) == 20 and sel["ddl"][1] == []
    assert len(sel["cdl"][0]) == 17
    assert sel["bs"][0] != sel["ddl"][0]
    other_seed = build_predictor(make_grid(c)[0], ws, planner, seed=1).predict(q).trace.retrieval
    assert [d["demo_id"] for d in other_seed["demos"]] != sel["bs"][0]  # a seed redraws bs


def test_unknown_predictor_kind():
    with pytest.raises(RunConfigError, match="valid: icl, recompose"):
        RunConfig(name="x", predictor={"kind": "vla"})


def test_an_evaluation_seed_redraws_the_baseline_and_reseeds_the_llm_sampler(shipped_copy, hashed_llm):
    from dr_core.run_config import RunConfig
    from dr_core.workspace import Workspace

    c = cfg(library=str(shipped_copy))
    ws = Workspace(shipped_copy, RunConfig(encoder="none", planner="expert").with_dr_config(c.dr_config))
    ws.use_llm(hashed_llm())
    planner = build_planner(RunConfig(planner="expert"), ws, task="close_drawer", seed=10_000)
    for m in make_grid(c):
        p = build_predictor(m, ws, planner, seed=2)
        assert (p.config.random_seed, p.config.sampling_seed) == (44, 2)


def _adapter(folder):
    """A one-layer adapter: enough for loading and naming (nothing is merged here)."""
    import json

    import numpy as np

    folder.mkdir(parents=True)
    p = "model.layers.0.self_attn.q_proj"
    np.savez(
        folder / "lora.npz",
        **{f"{p}.lora_a": np.zeros((2, 576), np.float32), f"{p}.lora_b": np.zeros((576, 2), np.float32)},
    )
    (folder / "train.json").write_text(json.dumps({"train": {"rank": 2, "alpha": 4.0}}))
    return folder


def test_a_tuned_embedded_model_adds_an_untuned_row_and_its_weights_to_the_run_hash(tmp_path):
    tuned = str(_adapter(tmp_path / "run"))
    c = EvalConfig(
        run=RunConfig(library="lib", llm={"backend": "embedded", "model": tuned}), tasks=("close_drawer",)
    )
    grid = make_grid(c)
    names = [m.name for m in grid]
    assert names == ["bs", "ddl", "cdl", "sa-icl", "sa-icl (oracle plan)", "sa-icl (untuned)"]
    untuned = grid[-1]
    assert untuned.llm["model"] == "untuned" and untuned.predictor.ablation == "sa-icl"
    assert c.llm_weights.endswith(")") and "lora-" in c.llm_weights
    u = EvalConfig(
        run=RunConfig(library="lib", llm={"backend": "embedded", "model": "untuned"}), tasks=("close_drawer",)
    )
    assert "sa-icl (untuned)" not in [m.name for m in make_grid(u)]
    assert u.llm_weights == "untuned" and u.config_hash() != c.config_hash()
