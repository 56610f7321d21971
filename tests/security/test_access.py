"""Item 3: without a login, import, robot connect and backend changes accept only what was named
at start-up; with a login Gradio asks for it on every call; the 3D view needs --auth off-host."""

from __future__ import annotations

import pytest

from tests.security.conftest import free_port

gr = pytest.importorskip("gradio")
from gradio_client import Client  # noqa: E402

from ui.access import AccessError, AccessPolicy  # noqa: E402


def _serve(ctx, auth=None):
    from ui.tabs import robot, settings

    with gr.Blocks() as app:
        robot.build(ctx)
        settings.build(ctx)
    port = free_port()
    app.launch(server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True, auth=auth)
    return app, f"http://127.0.0.1:{port}/"


@pytest.fixture(scope="module")
def open_dashboard(tmp_path_factory):
    from dr_core.workspace import Workspace
    from tests.security.conftest import make_library
    from ui.context import UIContext

    root = tmp_path_factory.mktemp("access")
    ws = Workspace(make_library(root / "lib"))
    ctx = UIContext(ws=ws)  # no login, no --data-root, no --robot-ip
    app, url = _serve(ctx)
    yield Client(url, verbose=False), ctx, root
    app.close()
    ws.close()


def test_import_outside_the_configured_roots_is_refused(open_dashboard):
    c, ctx, root = open_dashboard
    for src, out in [("/etc", str(root / "lib" / "x")), (str(root / "lib"), "/tmp/anywhere")]:
        with pytest.raises(Exception, match="outside the folders this dashboard may use without a login"):
            c.predict(src, out, "", api_name="/import_rlbench")
    assert not (root / "lib" / "x").exists()


def test_import_under_a_data_root_is_allowed(open_dashboard):
    from tests.rlbench_fixture import write_dataset

    c, ctx, root = open_dashboard
    write_dataset(root / "data" / "rlbench", episodes=1)
    ctx.access = AccessPolicy.make(login=False, data_roots=[ctx.ws.root, root / "data"])
    try:
        summary = c.predict(
            str(root / "data/rlbench"), str(root / "data/lib"), "", api_name="/import_rlbench"
        )
    finally:
        ctx.access = None
    assert "written to" in summary


def test_connect_to_an_address_not_given_at_start_up_is_refused(open_dashboard):
    c, _, _ = open_dashboard
    with pytest.raises(Exception, match="was not given at start-up"):
        c.predict("10.255.255.1", True, api_name="/_connect")
    assert "offline" in c.predict("", True, api_name="/_connect")[0]  # the offline dry run stays


def test_backend_changes_to_unknown_endpoints_or_outside_files_are_refused(open_dashboard, tmp_path):
    c, ctx, _ = open_dashboard
    before = ctx.ws.run
    with pytest.raises(Exception, match="LLM endpoint 'http://10.0.0.9:8000/v1' was not given"):
        c.predict(
            "openai", "m", "http://10.0.0.9:8000/v1", "none", "expert", "auto", api_name="/apply_backends"
        )
    model = tmp_path / "x.gguf"
    model.write_bytes(b"GGUF")
    with pytest.raises(Exception, match="model file .* is outside the folders"):
        c.predict("llama-cpp", str(model), "", "none", "expert", "auto", api_name="/apply_backends")
    assert ctx.ws.run == before


def test_with_a_login_every_call_needs_it(open_dashboard):
    from ui.context import UIContext

    _, ctx, root = open_dashboard
    login = UIContext(ws=ctx.ws, auth_enabled=True)
    app, url = _serve(login, auth=("ann", "secret"))
    try:
        with pytest.raises(Exception):  # noqa: B017 - gradio_client's type for a refused login varies
            Client(url, verbose=False).predict("", True, api_name="/_connect")
        c = Client(url, verbose=False, auth=("ann", "secret"))
        assert "offline" in c.predict("", True, api_name="/_connect")[0]
        with pytest.raises(Exception, match="RLBench folder not found"):  # past the access check
            c.predict(str(root / "nowhere"), str(root / "out"), "", api_name="/import_rlbench")
    finally:
        app.close()


def test_policy_rules():
    p = AccessPolicy.make(login=False, data_roots=["/srv/data"], robot_ips=["192.168.1.200"])
    p.check_path("/srv/data/agnostos", "RLBench folder")
    for bad in ("/srv/data/../etc", "/srv/database", "/"):
        with pytest.raises(AccessError):
            p.check_path(bad, "RLBench folder")
    p.check_robot_ip("192.168.1.200")
    with pytest.raises(AccessError):
        p.check_robot_ip("192.168.1.201")
    with pytest.raises(Exception, match="--robot-ip must be an IP address"):
        AccessPolicy.make(login=False, robot_ips=["robot.local; rm -rf"])


@pytest.mark.parametrize(
    "flags", [["--viser-host", "0.0.0.0"], ["--viser-host", "10.1.2.3", "--host", "127.0.0.1"]]
)
def test_viser_host_off_this_machine_needs_auth(flags, monkeypatch):
    import app

    monkeypatch.delenv("DR_AUTH", raising=False)
    with pytest.raises(SystemExit, match="exposes the 3D view to the network: pass --auth"):
        app.main(flags)


def test_a_symlink_inside_a_data_root_pointing_out_is_refused(tmp_path):
    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "escape").symlink_to("/etc")
    p = AccessPolicy.make(login=False, data_roots=[tmp_path / "root"])
    with pytest.raises(AccessError):
        p.check_path(tmp_path / "root" / "escape", "RLBench folder")


# -- Evaluation: the folders of Refresh, the run view and the quick run -------------------------


def _foreign_db(path, app_id=0):
    """Another application's SQLite file (what a run.db symlink or a stray folder may hold)."""
    import sqlite3

    path.parent.mkdir(parents=True, exist_ok=True)
    with sqlite3.connect(path) as c:
        c.execute(f"PRAGMA application_id = {app_id}")
        c.execute("CREATE TABLE accounts (name TEXT, balance REAL)")
        c.execute("INSERT INTO accounts VALUES ('ann', 12.5)")
    c.close()
    return path


def _digest(path):
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def eval_dashboard(tmp_path_factory):
    """The Evaluation tab without a login; its runs folder ($DR_RUNS) holds a symlinked run.db,
    a symlinked run folder, both leading to foreign SQLite files, and a foreign run.db."""
    import os

    from dr_core.workspace import Workspace
    from tests.security.conftest import make_library
    from ui.context import UIContext
    from ui.tabs import evaluation

    root = tmp_path_factory.mktemp("eval-access")
    outside = root / "outside"
    foreign = {
        "folder": _foreign_db(outside / "folder" / "run.db"),
        "linked_db": _foreign_db(outside / "linked.db"),
        "linked_folder": _foreign_db(outside / "linked-folder" / "run.db"),
        "inside": _foreign_db(root / "runs" / "inside" / "run.db"),
    }
    runs = root / "runs"
    (runs / "evil").mkdir(parents=True)
    (runs / "evil" / "run.db").symlink_to(foreign["linked_db"])
    (runs / "evil-folder").symlink_to(foreign["linked_folder"].parent)
    ws = Workspace(make_library(root / "lib"))
    ctx = UIContext(ws=ws)  # no login, no --data-root
    old = os.environ.get("DR_RUNS")
    os.environ["DR_RUNS"] = str(runs)
    try:
        with gr.Blocks() as app:
            evaluation.build(ctx, app)
    finally:
        if old is None:
            os.environ.pop("DR_RUNS")
        else:
            os.environ["DR_RUNS"] = old
    port = free_port()
    app.launch(server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True)
    digests = {k: _digest(p) for k, p in foreign.items()}
    yield Client(f"http://127.0.0.1:{port}/", verbose=False), foreign, digests, root
    app.close()
    ws.close()
    for k, p in foreign.items():  # every test leaves every foreign file as it was
        assert _digest(p) == digests[k], k


def test_evaluation_refresh_and_quick_run_outside_the_allowed_folders_are_refused(eval_dashboard):
    c, foreign, digests, root = eval_dashboard
    outside = foreign["folder"].parent.parent
    runs, _, status = c.predict(str(outside), None, api_name="/eval_refresh")
    assert "outside the folders this dashboard may use without a login" in status, status
    assert str(outside) not in str(runs)
    _, _, status = c.predict(str(outside), api_name="/eval_quick_run")
    assert "outside the folders this dashboard may use without a login" in status, status
    assert not (outside / "quick").exists()
    with pytest.raises(Exception, match="not in the list of choices"):  # never offered, so refused
        c.predict(str(foreign["folder"].parent), api_name="/eval_run")
    assert _digest(foreign["folder"]) == digests["folder"]


def test_evaluation_never_opens_a_run_db_linked_out_of_the_allowed_folders(eval_dashboard):
    c, foreign, digests, root = eval_dashboard
    for name in ("evil", "evil-folder"):  # never offered (the page's list is filtered), so refused
        with pytest.raises(Exception, match="not in the list of choices"):
            c.predict(str(root / "runs" / name), api_name="/eval_run")
    runs, hint, status = c.predict(str(root / "runs"), None, api_name="/eval_refresh")
    assert status.startswith("1 run(s) in"), status  # only the foreign file that lies inside
    assert "2 run folder(s) here link outside those folders and are not listed" in hint, hint
    assert _digest(foreign["linked_db"]) == digests["linked_db"]
    assert _digest(foreign["linked_folder"]) == digests["linked_folder"]


def test_evaluation_refuses_a_foreign_database_inside_the_runs_folder_unchanged(eval_dashboard):
    c, foreign, digests, root = eval_dashboard
    inside = str(foreign["inside"].parent)
    *_, status = c.predict(inside, api_name="/eval_run")
    assert "is an SQLite database but not a D&R run database" in status, status
    assert "left unchanged" in status
    assert _digest(foreign["inside"]) == digests["inside"]
    assert sorted(p.name for p in foreign["inside"].parent.iterdir()) == ["run.db"]


def test_policy_with_roots_and_folders_note(tmp_path):
    p = AccessPolicy.make(login=False, data_roots=[tmp_path / "lib"]).with_roots(tmp_path / "runs")
    p.check_path(tmp_path / "runs" / "quick", "runs folder")
    with pytest.raises(AccessError):
        p.check_path(tmp_path / "elsewhere", "runs folder")
    note = p.folders_note()
    assert f"`{tmp_path / 'lib'}`" in note and f"`{tmp_path / 'runs'}`" in note and "--data-root" in note
    assert "logged in" in AccessPolicy.make(login=True).folders_note()
