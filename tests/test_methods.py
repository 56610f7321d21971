"""One method spec: the registry, its round trip, and the dashboard and ``dr eval`` building the
same predictor for the same method."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from dr_core.exceptions import DRError
from dr_core.methods import (
    METHODS,
    choose,
    llm_settings,
    method_names,
    parse_method,
)
from dr_core.recompose.predictors import ABLATIONS, ICLPredictor, RetargetBaseline
from dr_core.run_config import PredictorConfig, RunConfig, RunConfigError

SHIPPED = Path(__file__).resolve().parents[1] / "assets" / "library"
TASK = "close_drawer"


def test_the_registry_holds_the_papers_table_and_the_recomposer():
    assert list(METHODS) == ["bs", "ddl", "cdl", "sa-icl", "recompose"]
    assert [METHODS[a].selection for a in ABLATIONS] == ["random", "dynamic", "dual", "dual"]
    assert choose("sa-icl", RunConfig()).description.startswith("SA-ICL")
    assert method_names("icl") == ["bs", "ddl", "cdl", "sa-icl"]
    assert parse_method("icl/bs") is METHODS["bs"] and parse_method("ICL") is METHODS["sa-icl"]
    assert parse_method("recompose/ddl") == PredictorConfig(kind="recompose", ablation="ddl")
    assert choose("recompose/sa-icl", RunConfig()).name == "recompose"
    with pytest.raises(RunConfigError, match="valid: bs, ddl, cdl, sa-icl, recompose"):
        parse_method("x-icm")


def test_a_choice_keeps_the_sessions_settings():
    session = RunConfig(
        planner="expert",
        encoder="none",
        predictor={"ablation": "bs", "retrieval": {"k_sim": 5}, "prompt_style": "xicm"},
        codec={"rotation_rounding": "round"},
    )
    run = choose("recompose/ddl", session)
    assert (run.predictor.kind, run.predictor.ablation, run.name) == ("recompose", "ddl", "recompose/ddl")
    assert (run.planner, run.encoder, run.predictor.retrieval.k_sim) == ("expert", "none", 5)
    assert (run.predictor.prompt_style, run.codec.rotation_rounding) == ("xicm", "round")
    assert choose("cdl", run).name == "cdl"  # a derived name follows the new choice


def test_llm_settings_are_assembled_once():
    assert llm_settings("embedded") == {"backend": "embedded", "runtime": "auto"}
    assert llm_settings("smollm2", runtime="llama-cpp", isolation="auto") == {
        "backend": "embedded",
        "isolation": "auto",
        "runtime": "llama-cpp",
    }
    spec = llm_settings("openai", model=" qwen ", base_url="http://h:1/v1", record_path="r.jsonl")
    assert spec == {
        "backend": "openai",
        "model": "qwen",
        "base_url": "http://h:1/v1",
        "record_path": "r.jsonl",
        "record_mode": "auto",
    }
    with pytest.raises(DRError, match="unknown LLM backend"):
        llm_settings("gpt-9")


# -- the dashboard and dr eval build the same predictor --------------------------------------------
class _NoLLM:
    """Never asked: the episode runner is replaced before any decision."""

    name, model = "none", "none"

    def complete(self, *a: Any, **k: Any) -> Any:
        raise AssertionError("no decision should be made")


def _behaviour(p: Any) -> tuple[Any, ...]:
    """What decides a predictor's behaviour (its name aside: a grid names its columns)."""
    planner = type(p.planner).__name__ if p.planner is not None else None
    if isinstance(p, ICLPredictor):
        return (ICLPredictor, p.config, planner, p.library.codec.rotation_rounding)
    assert isinstance(p, RetargetBaseline)
    return (
        RetargetBaseline,
        p.retrieval,
        p.selection,
        p.random_seed,
        planner,
        p.library.codec.rotation_rounding,
    )


class _Captured(Exception):
    pass


def _capture(into: list[Any]):
    def fake_run_episode(env: Any, predictor: Any, **kw: Any) -> Any:
        into.append(predictor)
        raise _Captured

    return fake_run_episode


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    if not (SHIPPED / "library.db").exists():
        pytest.skip("no shipped library")
    pytest.importorskip("mujoco")
    from dr_core.data.paths import copy_library

    return copy_library(SHIPPED, tmp_path_factory.mktemp("lib") / "library")


def _dashboard(library: Path, name: str, monkeypatch) -> list[Any]:
    """What the Rollout tab (and, for ICL methods, the Retrieval tab) runs for ``name``."""
    import dr_core.workbench.rollout as rollout_wb
    from dr_core.workbench import retrieval as retrieval_wb
    from dr_core.workspace import Workspace

    ws = Workspace(library, RunConfig(encoder="none", planner="expert"))
    ws.use_llm(_NoLLM())
    built: list[Any] = []
    try:
        with monkeypatch.context() as patch:
            patch.setattr(rollout_wb, "run_episode", _capture(built))
            job = rollout_wb.RolloutRunner(ws).start(TASK, 0, name, max_steps=1)
            job.thread.join(timeout=600)
        assert len(built) == 1, job.error
        if parse_method(name).kind == "icl":
            s = retrieval_wb.RetrievalSession(ablation=name)
            retrieval_wb.load_scene(ws, s, TASK, 0, None)
            built.append(retrieval_wb._predictor(ws, s))
    finally:
        ws.close()
    return built


def _evaluation(library: Path, name: str, tmp_path: Path, monkeypatch) -> Any:
    """What ``dr eval`` runs for ``name``: its grid method, through the episode worker."""
    import dr_core.evaluation.runner as runner
    import dr_core.rollout
    from dr_core.evaluation import EpisodeWorker, EvalConfig, make_grid

    m = parse_method(name)
    config = EvalConfig(
        run=RunConfig(library=str(library), planner="expert", encoder="none", predictor={"kind": m.kind}),
        tasks=(TASK,),
        seeds=1,
        episodes=1,
        grid="components",
        grid_values=(m.ablation,),
        oracle_row=False,
    )
    # (With the tuned embedded model the sa-icl grid also holds its untuned row.)
    method = next(g for g in make_grid(config) if g.value == m.ablation and "untuned" not in g.name)
    built: list[Any] = []
    # The worker imports run_episode inside EpisodeWorker.run: replace it at its source, for this
    # run only (a module first imported while the patch holds would keep the fake for good).
    with monkeypatch.context() as patch:
        patch.setattr(dr_core.rollout, "run_episode", _capture(built))
        worker = EpisodeWorker(config, tmp_path / f"run-{name}", llm=_NoLLM())
        try:
            row = worker.run(runner.WorkUnit(method=method.name, task=TASK, episode=0, seed=0))
        finally:
            worker.close()
    assert "_Captured" in row.reason, row.reason
    return built[0]


# Every registry entry, and the recomposer on the random draw (once run as the full method).
@pytest.mark.parametrize("name", [*METHODS, "recompose/bs"])
def test_the_dashboard_and_dr_eval_build_the_same_predictor(name, library, tmp_path, monkeypatch):
    evaluated = _evaluation(library, name, tmp_path, monkeypatch)
    for shown in _dashboard(library, name, monkeypatch):
        assert _behaviour(shown) == _behaviour(evaluated)
    expected = parse_method(name)
    assert _behaviour(evaluated)[0] is (ICLPredictor if expected.kind == "icl" else RetargetBaseline)
    if expected.kind == "recompose":
        assert evaluated.selection == expected.selection
    else:
        a = ABLATIONS[expected.ablation]
        assert (evaluated.config.selection, evaluated.config.skills) == (a.selection, a.skills)


def test_a_method_with_other_settings_changes_the_built_predictor(library):
    """The factory honours every setting: not only the ablation but retrieval and rounding."""
    from dr_core.methods import build_planner, build_predictor
    from dr_core.workspace import Workspace

    ws = Workspace(library, RunConfig(encoder="none", planner="expert"))
    try:
        m = choose("recompose", ws.run).override(
            predictor={"retrieval": {"k_sim": 4}}, codec={"rotation_rounding": "round"}
        )
        view = ws.derive(m)
        p = build_predictor(m, view, build_planner(m, view, task=TASK, seed=0), seed=1)
        assert (p.retrieval.k_sim, p.random_seed, p.library.codec.rotation_rounding) == (4, 43, "round")
    finally:
        ws.close()


def test_the_embedded_model_reads_its_compact_profile():
    from dr_core.methods import EMBEDDED_PROFILE, embedded_profile

    paper = RunConfig()
    style, r = embedded_profile(choose("sa-icl", paper))
    assert (style, r.k_sim, r.k_cov) == ("relative", EMBEDDED_PROFILE["k_sim"], EMBEDDED_PROFILE["k_cov"])
    assert EMBEDDED_PROFILE == {"prompt_style": "relative", "k_sim": 3, "k_cov": 1}  # the preset's
    style, r = embedded_profile(choose("bs", paper))  # no skills: X-ICM's prompt, the same demo count
    assert (style, r.k_sim, r.k_cov) == (None, 3, 1)
    own = paper.override(predictor={"retrieval": {"k_sim": 10, "k_cov": 2}})
    assert embedded_profile(own) == ("relative", own.predictor.retrieval)  # the user's numbers stay
    named = paper.override(predictor={"prompt_style": "skill_augmented"})
    assert embedded_profile(named)[0] == "skill_augmented"
    served = paper.override(llm={"backend": "openai", "model": "qwen", "base_url": "http://x/v1"})
    assert embedded_profile(served) == (
        None,
        paper.predictor.retrieval,
    )  # a real model reads the paper's prompt
    assert embedded_profile(choose("recompose", paper)) == (None, paper.predictor.retrieval)
