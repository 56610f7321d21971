"""The Evaluation tab's logic on a real (tiny) `dr eval` run."""

from __future__ import annotations

import pytest

from dr_core.exceptions import DRError
from dr_core.run_config import RunConfig
from dr_core.workbench import evaluation as wb

pytest.importorskip("mujoco")


@pytest.fixture
def run_dir(library_dir, tmp_path):
    from dr_core.evaluation import EvalConfig, run_evaluation

    cfg = EvalConfig(
        run=RunConfig(
            library=str(library_dir), planner="expert", encoder="none", predictor={"kind": "recompose"}
        ),
        tasks=("close_drawer",),
        seeds=1,
        episodes=1,
        max_steps=2,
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


def test_runs_folder_default_is_under_the_library_not_the_working_directory(tmp_path, monkeypatch):
    """Without $DR_RUNS the dashboard's runs go under the library (a folder it may write), not
    into the server's working directory (a source checkout when started from one)."""
    monkeypatch.delenv("DR_RUNS", raising=False)
    monkeypatch.chdir(tmp_path)
    library = tmp_path / "lib"
    assert wb.runs_root(library) == (library / "runs").resolve()
    monkeypatch.setenv("DR_RUNS", "elsewhere")  # the operator's choice, spelled absolute
    assert wb.runs_root(library) == (tmp_path / "elsewhere").resolve()


def test_run_choices_and_the_quick_runs_folder_are_spelled_alike(tmp_path, monkeypatch):
    """A relative runs folder gave choices ['runs/quick'] and the value <cwd>/runs/quick, which
    Gradio refused ("not in the list of choices")."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs" / wb.QUICK_RUN).mkdir(parents=True)
    (tmp_path / "runs" / wb.QUICK_RUN / "run.db").write_bytes(b"")
    (tmp_path / "real").mkdir()
    (tmp_path / "runs" / "linked").symlink_to(tmp_path / "real")
    (tmp_path / "real" / "run.db").write_bytes(b"")
    out = wb.quick_run_args("runs")[-1]
    assert out in wb.list_runs("runs") and out == wb.quick_run_dir("runs")
    assert wb.list_runs("runs") == [str(tmp_path / "real"), str(tmp_path / "runs" / wb.QUICK_RUN)]


def _row():
    from dr_core.evaluation import EpisodeRow

    return EpisodeRow(
        method="bs",
        task="close_drawer",
        episode=0,
        seed=0,
        env_seed=0,
        variation=0,
        success=True,
        outcome="success",
        reason="",
        steps=1,
        wall_s=0.1,
        trace={},
    )


def _tiny_run(run_dir):
    from dr_core.evaluation import EvalConfig, RunStore

    cfg = EvalConfig(run=RunConfig(library="lib", predictor={"kind": "recompose"}), tasks=("close_drawer",))
    with RunStore.create(run_dir, cfg, [{"name": "bs"}]) as store:
        store.add(_row())
    return run_dir


def _digest(path):
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_foreign_sqlite_file_is_refused_unchanged(tmp_path):
    """Opening a run read another application's database read-write: it added the run tables and
    switched the file to WAL before saying it "holds no run"."""
    import sqlite3

    folder = tmp_path / "foreign"
    folder.mkdir()
    with sqlite3.connect(folder / "run.db") as c:
        c.execute("CREATE TABLE secrets (k TEXT, v TEXT)")
        c.execute("INSERT INTO secrets VALUES ('a', 'b')")
    c.close()
    before = _digest(folder / "run.db")
    with pytest.raises(DRError, match="not a D&R run database .* left unchanged"):
        wb.run_view(str(folder))
    with pytest.raises(DRError, match="not a D&R run database"):
        wb.episode_trace(str(folder), "bs", "close_drawer", 0, 0)
    assert _digest(folder / "run.db") == before
    assert sorted(p.name for p in folder.iterdir()) == ["run.db"]  # no -wal/-shm either

    with sqlite3.connect(folder / "other.db") as c:
        c.execute("PRAGMA application_id = 1234")
        c.executescript("CREATE TABLE runs (x); CREATE TABLE episodes (y);")
    c.close()
    (folder / "run.db").unlink()
    (folder / "other.db").rename(folder / "run.db")
    before = _digest(folder / "run.db")
    with pytest.raises(DRError, match="belongs to another application \\(SQLite application id 0x4d2\\)"):
        wb.run_view(str(folder))
    assert _digest(folder / "run.db") == before

    (folder / "run.db").unlink()
    with sqlite3.connect(folder / "run.db") as c:  # a WAL database: a reader would add -shm, -wal
        c.execute("PRAGMA journal_mode=WAL")
        c.execute("CREATE TABLE secrets (k TEXT, v TEXT)")
    c.close()
    before = _digest(folder / "run.db")
    with pytest.raises(DRError, match="not a D&R run database"):
        wb.run_view(str(folder))
    assert _digest(folder / "run.db") == before
    assert sorted(p.name for p in folder.iterdir()) == ["run.db"]


def test_a_run_being_written_is_shown(tmp_path):
    """A run whose first commits are still in its WAL (dr eval running) opens for reading."""
    from dr_core.evaluation import EvalConfig, RunStore

    cfg = EvalConfig(run=RunConfig(library="lib", predictor={"kind": "recompose"}), tasks=("close_drawer",))
    with RunStore.create(tmp_path / "run", cfg, []) as writer:
        assert (tmp_path / "run" / "run.db-wal").stat().st_size > 0
        with RunStore.open(tmp_path / "run") as reader:
            assert reader.config() == cfg and reader.count() == 0
        writer.add(_row())
        with RunStore.open(tmp_path / "run") as reader:
            assert reader.count() == 1


def test_a_run_is_read_read_only(tmp_path):
    """Showing a run never writes its database (SQLite mode=ro); a write through it is refused."""
    import sqlite3

    from dr_core.evaluation import RunStore

    run = _tiny_run(tmp_path / "run")
    before = _digest(run / "run.db")
    with RunStore.open(run) as store:
        assert [r.episode for r in store.rows()] == [0]
        with pytest.raises(sqlite3.OperationalError, match="readonly"):
            store._conn.execute("CREATE TABLE x (y)")
    assert _digest(run / "run.db") == before
    with sqlite3.connect(run / "run.db") as c:
        assert c.execute("PRAGMA application_id").fetchone()[0] == 0x44527275  # marks a D&R run
    c.close()


def test_a_side_file_linked_to_another_file_is_refused(tmp_path):
    """A reader of a WAL database writes its -shm file: hard-linked to another file, that file
    was overwritten."""
    import os

    from dr_core.evaluation import RunStore

    run = _tiny_run(tmp_path / "run")
    for side in ("run.db-wal", "run.db-shm"):
        (run / side).unlink(missing_ok=True)
    victim = tmp_path / "victim.txt"
    victim.write_bytes(b"precious " * 1000)
    before = _digest(victim)
    os.link(victim, run / "run.db-shm")
    with pytest.raises(DRError, match="run.db-shm is a link or not a plain file"):
        RunStore.open(run)
    assert _digest(victim) == before
