"""app.py: binding beyond this machine needs a login, and bad flags say what is valid."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import app  # noqa: E402


def test_loopback_needs_no_login():
    assert app.check_auth("127.0.0.1", "") is None
    assert app.check_auth("127.0.0.1", "ana:secret") == ("ana", "secret")


def test_other_addresses_need_a_login():
    with pytest.raises(SystemExit, match="pass --auth user:password"):
        app.check_auth("0.0.0.0", "")
    assert app.check_auth("0.0.0.0", "ana:secret") == ("ana", "secret")
    with pytest.raises(SystemExit, match="--auth must be user:password"):
        app.check_auth("0.0.0.0", "ana")


def test_missing_library_is_one_clear_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "app.py"), "--library", str(tmp_path / "nope"), "--viser-port", "0"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode == 2 and "error:" in proc.stderr and "Traceback" not in proc.stderr


def _ctx(tmp_path, auth_enabled=False):
    """What launch_kwargs reads of a UIContext: the library's store and root, exports, login."""
    from types import SimpleNamespace

    from dr_core.data.store import LibraryStore
    from tests.security.conftest import make_library

    store = LibraryStore.open(make_library(tmp_path / "lib"))
    ws = SimpleNamespace(root=store.root, store=store)
    return SimpleNamespace(ws=ws, export_dir=tmp_path / "export", auth_enabled=auth_enabled), store


def test_gradio_share_in_the_environment_without_a_login_is_refused(tmp_path):
    env = {**os.environ, "GRADIO_SHARE": "true"}
    env.pop("DR_AUTH", None)
    args = [sys.executable, str(ROOT / "app.py"), "--library", str(tmp_path / "nope"), "--viser-port", "0"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "GRADIO_SHARE=true" in proc.stderr and "--auth user:password" in proc.stderr, proc.stderr
    with pytest.raises(SystemExit, match="--share opens a public gradio.live link"):
        app.check_share(True, None)


def test_sharing_is_explicit_and_needs_a_login(monkeypatch):
    monkeypatch.delenv("GRADIO_SHARE", raising=False)
    assert app.check_share(False, None) is False
    assert app.check_share(True, ("ana", "secret")) is True
    monkeypatch.setenv("GRADIO_SHARE", "true")
    assert app.check_share(False, ("ana", "secret")) is True  # asked for, with a login


def test_launch_kwargs_carry_share_false_unless_asked_with_a_login(tmp_path):
    pytest.importorskip("gradio")
    from ui.app import launch_kwargs

    ctx, store = _ctx(tmp_path)
    try:
        assert launch_kwargs(ctx)["share"] is False
        with pytest.raises(ValueError, match="pass --auth user:password"):
            launch_kwargs(ctx, share=True)
        ctx.auth_enabled = True
        assert launch_kwargs(ctx, share=True)["share"] is True
    finally:
        store.close()


def test_launch_kwargs_are_launch_parameters_and_skip_only_the_self_check(tmp_path):
    gr = pytest.importorskip("gradio")
    import inspect

    from ui.app import launch_kwargs

    ctx, store = _ctx(tmp_path)
    try:
        kwargs = launch_kwargs(ctx)
    finally:
        store.close()
    assert set(kwargs) <= set(inspect.signature(gr.Blocks.launch).parameters)
    assert kwargs["_frontend"] is False
    # Gradio uses the switch for one thing only: the 3 s HEAD of the page (networking.url_ok).
    uses = [line for line in inspect.getsource(gr.Blocks.launch).splitlines() if "_frontend" in line]
    assert len(uses) == 2 and "networking.url_ok(self.local_url)" in uses[1], uses


def test_a_page_slower_than_gradios_self_check_still_starts(tmp_path):
    """Gradio's self-check gives the page 3 s; on a busy machine it takes longer. A page held
    back 4 s stands for that machine (the delay is the cause, not an assertion)."""
    gr = pytest.importorskip("gradio")
    import asyncio

    from starlette.middleware import Middleware

    from tests.security.conftest import free_port
    from ui.app import launch_kwargs

    class SlowPage:
        def __init__(self, inner):
            self.inner = inner

        async def __call__(self, scope, receive, send):
            if scope.get("type") == "http" and scope.get("method") == "HEAD" and scope.get("path") == "/":
                await asyncio.sleep(4)
            await self.inner(scope, receive, send)

    ctx, store = _ctx(tmp_path)
    kwargs = launch_kwargs(ctx)
    kwargs["app_kwargs"]["middleware"].append(Middleware(SlowPage))
    with gr.Blocks() as demo:
        gr.Textbox("hello")
    try:
        demo.launch(
            server_name="127.0.0.1", server_port=free_port(), prevent_thread_lock=True, quiet=True, **kwargs
        )
        from ui.app import wait_until_serving  # app.py's own wait for the page

        wait_until_serving(demo.local_url)
        assert demo.is_running
    finally:
        demo.close()
        store.close()


@pytest.mark.slow
def test_the_dashboard_starts_beside_two_busy_loops(tmp_path):
    pytest.importorskip("gradio")
    from tests.security.conftest import free_port
    from tests.ui.test_browser import copy_library

    library = copy_library(tmp_path / "library")
    port = free_port()
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"), "DR_RUNS": str(tmp_path / "runs")}
    env.pop("GRADIO_SHARE", None)
    args = ["--library", str(library), "--port", str(port), "--viser-port", "0", "--planner", "expert"]
    log = open(tmp_path / "app.log", "w")
    dash = subprocess.Popen(
        [sys.executable, str(ROOT / "app.py"), *args, "--encoder", "none"],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
        cwd=ROOT,
    )
    try:
        import time

        import httpx

        answered = None
        deadline = time.monotonic() + 600  # a bound on the wait, not a timing assertion
        while answered is None and dash.poll() is None and time.monotonic() < deadline:
            try:
                answered = httpx.get(f"http://127.0.0.1:{port}/", timeout=60).status_code
            except httpx.HTTPError:
                time.sleep(2)
        out = (tmp_path / "app.log").read_text()
        assert (answered, dash.poll()) == (200, None), out[-3000:]
        assert "When localhost is not accessible" not in out
    finally:
        for p in [dash, *busy]:
            p.kill()
            p.wait()
        log.close()
