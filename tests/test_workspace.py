"""The composition root on a copy of the shipped library."""

from __future__ import annotations

from pathlib import Path

import pytest

from dr_core.methods import build_planner, build_predictor, choose
from dr_core.recompose.predictors import PredictorError
from dr_core.run_config import RunConfig, RunConfigError
from dr_core.workspace import Workspace

SHIPPED = Path(__file__).resolve().parents[1] / "assets" / "library"


@pytest.fixture
def ws(tmp_path):
    if not (SHIPPED / "library.db").exists():
        pytest.skip("no shipped library")
    from dr_core.data.paths import copy_library

    w = Workspace(copy_library(SHIPPED, tmp_path / "library"), RunConfig(planner="expert"))
    yield w
    w.close()


def test_views_share_demos_and_models(ws):
    view = ws.derive(RunConfig(encoder="none", planner="expert"))
    assert view.demos() is ws.demos()
    ws.invalidate()
    assert view.generation == ws.generation == 1 and view.demos() is ws.demos()
    assert view.features() is None  # no encoder: retrieval by plan similarity alone


@pytest.fixture
def small_library(tmp_path):
    """A copy of the shipped library cut to 8 demos (EfficientNet-Lite0 encodes each image on
    the CPU)."""
    if not (SHIPPED / "library.db").exists():
        pytest.skip("no shipped library")
    from dr_core.data.paths import copy_library
    from dr_core.data.store import LibraryStore

    path = copy_library(SHIPPED, tmp_path / "small")
    with LibraryStore.open(path) as store:
        for demo_id in store.demo_ids()[8:]:
            store.delete_demo(demo_id)
    return path


def test_features_are_computed_once_and_cached_on_disk(small_library):
    pytest.importorskip("torch")
    ws = Workspace(small_library, RunConfig(planner="expert"))
    f = ws.features()
    assert f.shape == (len(ws.demos()), 1280) == (8, 1280)
    assert ws.features() is f
    assert list((ws.root / "features").glob("*.npz"))
    ws.close()


def test_a_parallel_evaluation_encodes_the_library_before_its_workers_start(small_library, monkeypatch):
    """Its workers then load the cached features: none of them encodes the library again."""
    pytest.importorskip("torch")
    from dr_core.evaluation import EvalConfig
    from dr_core.evaluation.grids import make_grid
    from dr_core.evaluation.runner import encode_library_once

    cfg = EvalConfig(
        run=RunConfig(library=str(small_library), predictor={"kind": "recompose"}), tasks=("close_drawer",)
    )
    encode_library_once(cfg, make_grid(cfg))
    ws = Workspace(small_library, RunConfig(planner="expert"))  # as a worker opens it

    def encode(self, images):
        raise AssertionError(f"a worker encoded {len(images)} library image(s) again")

    monkeypatch.setattr(type(ws.encoder()), "encode", encode)
    assert ws.features().shape == (8, 1280)
    ws.close()


def test_expert_plan_and_predictors(ws):
    from dr_core.envs import task_names

    task = task_names("unseen")[0]
    plan = ws.expert_plan(task, 0)
    assert plan and all(hasattr(s, "verb") for s in plan)
    assert ws.expert_plan(task, 0) is plan  # cached
    view = ws.derive(RunConfig(encoder="none", planner="expert"))
    method = choose("recompose", view.run)
    rec = build_predictor(method, view, build_planner(method, view, task=task, seed=0))
    assert rec.name == "recompose" and rec.selection == "dual"
    with pytest.raises(RunConfigError, match="valid: bs, ddl, cdl, sa-icl, recompose"):
        choose("magic", view.run)
    with pytest.raises(PredictorError, match="needs the task"):
        build_planner(method, view)
    with pytest.raises(Exception, match="valid: llm, expert"):
        RunConfig(planner="oracle")


def test_the_recomposer_honours_its_ablation(ws):
    """The dashboard's recomposer once ignored the ablation the evaluation honoured."""
    from dr_core.envs import task_names

    view = ws.derive(RunConfig(encoder="none", planner="expert"))
    method = choose("recompose/bs", view.run)
    planner = build_planner(method, view, task=task_names("unseen")[0], seed=0)
    rec = build_predictor(method, view, planner)
    assert (rec.selection, rec.name) == ("random", "recompose/bs")


def test_the_embedded_model_plans_untuned_while_a_given_client_serves_both(ws):
    view = ws.derive(ws.run.override(llm={"backend": "embedded"}))
    assert view.planner_spec() == {"backend": "embedded", "model": "untuned"}
    other = ws.derive(ws.run.override(llm={"backend": "openai", "model": "qwen"}))
    assert other.planner_spec() == {"backend": "openai", "model": "qwen"}  # only the embedded one
    actor, planner = object(), object()
    view.use_llm(actor)  # a test's scripted client: the planner uses it too
    assert view.llm() is actor and view.planner_llm() is actor
    view.use_planner_llm(planner)  # the evaluation's own recording of the planner's model
    assert view.llm() is actor and view.planner_llm() is planner
