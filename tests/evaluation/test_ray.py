"""Running a grid on Ray: a local instance, and a cluster of a head and a worker node.

The cluster is real: ``ray start --head`` and ``ray start --address`` as separate processes on
this machine (two raylets of one CPU each), which is what a user starts on two machines. Both
Ray tests live in this one module because ``ray stop`` ends every Ray process of the user, and
pytest-xdist keeps one module on one worker; the local-instance test runs before the cluster
starts, so it cannot join it.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from dr_core.envs import task_names
from dr_core.evaluation import EvalError, RunStore, build_report, run_evaluation

RAY = Path(sys.executable).parent / "ray"
L2_TASK = task_names("unseen_l2")[0]


def table(run_dir):
    with RunStore.open(run_dir) as store:
        return sorted(
            (r.method, r.task, r.episode, r.seed, r.success, r.outcome, r.steps) for r in store.rows()
        )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_cli(*args: str, env: dict[str, str]) -> None:
    r = subprocess.run([str(RAY), *args], env=env, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, f"ray {' '.join(args)}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """The address of a running two-node Ray cluster (a head and one worker node)."""
    pytest.importorskip("ray")
    if not RAY.exists():
        pytest.skip(f"no ray command beside {sys.executable}")
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "PYTHONPATH": str(Path(__file__).parents[2])}
    port = _free_port()
    common = ("--num-cpus=1", "--disable-usage-stats")
    try:
        _ray_cli("start", "--head", f"--port={port}", "--include-dashboard=false", *common, env=env)
        _ray_cli("start", f"--address=127.0.0.1:{port}", *common, env=env)
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run([str(RAY), "stop", "--force"], env=env, capture_output=True, timeout=120)


def test_ray_path_on_a_local_instance(tmp_path, recompose_config):
    ray = pytest.importorskip("ray")
    cfg = replace(recompose_config, tasks=("close_drawer",), seeds=1)
    run_evaluation(cfg, tmp_path / "local", progress=False)
    try:
        out = run_evaluation(cfg, tmp_path / "ray", ray_address="local", progress=False)
    finally:
        ray.shutdown()
    assert out.done == 3 and out.harness_errors == 0 and len(out.ray_nodes) == 1
    assert table(tmp_path / "local") == table(tmp_path / "ray")


def test_missing_ray_says_how_to_install(tmp_path, recompose_config, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(EvalError, match="needs Ray, which is not installed: pip install 'ray\\[default\\]'"):
        run_evaluation(recompose_config, tmp_path, ray_address="local", progress=False)


def test_an_address_nobody_listens_at_fails_at_once(tmp_path, recompose_config):
    port = _free_port()  # bound and released: nothing listens there
    with pytest.raises(EvalError, match=f"no Ray cluster answers at 127.0.0.1:{port}.*ray start --head"):
        run_evaluation(recompose_config, tmp_path / "a", ray_address=f"127.0.0.1:{port}", progress=False)
    with pytest.raises(EvalError, match="must be 'local', 'auto', HOST:PORT.*got 'cluster'"):
        run_evaluation(recompose_config, tmp_path / "b", ray_address="cluster", progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


@pytest.mark.slow
def test_a_two_node_cluster_records_replies_that_give_its_table_locally(tmp_path, cluster, recompose_config):
    """The embedded model decides on both nodes, its replies recorded in the run; a local run
    replaying them gives the same table and report."""
    import ray

    cfg = replace(
        recompose_config,
        tasks=("close_drawer", L2_TASK),  # two scenes: one per node at a time
        seeds=1,
        episodes=1,
        max_steps=2,
        grid_values=("sa-icl",),  # the skill-augmented prompt: the short one on 2 cores
        run=recompose_config.run.override(
            predictor={"kind": "icl"}, llm={"backend": "embedded", "model": "untuned"}
        ),
    )
    try:
        out = run_evaluation(cfg, tmp_path / "cluster", ray_address=cluster, progress=False)
        alive = [n for n in ray.nodes() if n["Alive"]]
    finally:
        ray.shutdown()
    assert len(alive) == 2
    assert out.done == 2 and out.harness_errors == 0
    assert len(out.ray_nodes) == 2, out.ray_nodes  # each node ran a scene
    shutil.copytree(tmp_path / "cluster" / "llm", tmp_path / "local" / "llm")
    run_evaluation(cfg, tmp_path / "local", record_mode="replay", progress=False)
    assert table(tmp_path / "local") == table(tmp_path / "cluster")
    local, remote = build_report(tmp_path / "local"), build_report(tmp_path / "cluster")
    assert local["results"] == remote["results"] and local["config_hash"] == remote["config_hash"]
    with RunStore.open(tmp_path / "local") as store:
        d = store.trace("sa-icl", L2_TASK, 0, 0)["decisions"][0]
    assert d["llm"]["replayed"] is True


@pytest.mark.slow
def test_the_cli_runs_on_the_cluster_and_names_its_nodes(tmp_path, cluster, shipped_copy):
    """`dr eval --ray-address HOST:PORT`, the README's command, against the same cluster."""
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "dr_core",
            "eval",
            "--library",
            str(shipped_copy),
            "--predictor",
            "recompose",
            "--planner",
            "expert",
            "--encoder",
            "none",  # the default encoder would compute the library's features on each node
            "--tasks",
            f"close_drawer,{L2_TASK}",
            "--seeds",
            "1",
            "--episodes",
            "1",
            "--max-steps",
            "2",
            "--grid",
            "components",
            "--values",
            "cdl",
            "--ray-address",
            cluster,
            "--out",
            str(tmp_path / "run"),
            "--no-progress",
            "--no-figures",
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[2])},
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Ray: 2 node(s) ran episodes" in r.stdout, r.stdout[-2000:]
