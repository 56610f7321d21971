"""The Rollout tab's live demo mode and its UX fixes in headless Debian Chromium.

One in-process dashboard (real Gradio, real viser, real MuJoCo; a scripted stand-in only for the
7B model) serves every test of the module. Checked: at 1x the playback lasts at least the
episode's sim time, with the step counter moving and the instruction and outcome overlaid in the
3D view; a recorded run replays with pause and speed; Stop during an LLM decision says so at
once, cancels the request and runs no action; a second session is told whose run the view
shows; the xArm status line holds only the current state. With ``$DR_SCREENSHOT_DIR`` set, the
live view lands there as ``rollout_live.png``.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import sqlite3
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
viser = pytest.importorskip("viser")
webdriver = pytest.importorskip("selenium.webdriver")
from selenium.common.exceptions import TimeoutException  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from tests.ui.browser_kit import CHROMEDRIVER, CHROMIUM, chromium, free_port, open_tab, text_of  # noqa: E402

_here = Path(__file__).resolve().parent
_c = importlib.util.spec_from_file_location("_ui_conftest", _here / "conftest.py")
_conf = importlib.util.module_from_spec(_c)
_c.loader.exec_module(_conf)

pytestmark = [
    pytest.mark.skipif(
        not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
        reason="Debian chromium and chromium-driver are not installed (bash scripts/setup.sh test installs "
        "them)",
    ),
    pytest.mark.slow,
]


class ThinkingLLM:
    """A 7B model that thinks until cancelled (what WorkerLLM.cancel does to its worker)."""

    def __new__(cls):
        from dr_core.llm.base import BaseClient
        from dr_core.llm.exceptions import LLMCancelledError

        class _Client(BaseClient):
            name, model = "slow", "thinking"

            def __init__(self):
                super().__init__()
                self.in_flight = threading.Event()
                self.cancelled = threading.Event()

            def _generate(self, messages, settings, constraint):
                self.in_flight.set()
                self.cancelled.wait(timeout=60)
                raise LLMCancelledError("slow (thinking): request cancelled")

            def cancel(self, thread: int | None = None) -> bool:
                running = self.in_flight.is_set() and not self.cancelled.is_set()
                self.cancelled.set()
                return running

        return _Client()


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    from dr_core.run_config import RunConfig
    from dr_core.workbench.rollout import RolloutRunner
    from dr_core.workspace import Workspace
    from ui.app import build_app, launch_kwargs
    from ui.context import UIContext

    if not (_conf.SHIPPED / "library.db").exists():
        pytest.skip("the shipped library is missing; build it with dr build-library")
    lib = tmp_path_factory.mktemp("lib") / "library"
    shutil.copytree(_conf.SHIPPED, lib, ignore=shutil.ignore_patterns("*.db-wal", "*.db-shm", "features"))
    src, out = sqlite3.connect(_conf.SHIPPED / "library.db"), sqlite3.connect(lib / "library.db")
    src.backup(out)
    src.close()
    out.close()
    ws = Workspace(lib, RunConfig(planner="expert", encoder="none"))
    llm = ThinkingLLM()
    ws.use_llm(llm)
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    url = f"http://127.0.0.1:{server.get_port()}"
    ctx = UIContext(ws=ws, runner=RolloutRunner(ws, server), viser_url=url)
    blocks = build_app(ctx)
    port = free_port()
    blocks.launch(
        server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True, **launch_kwargs(ctx)
    )
    try:
        yield f"http://127.0.0.1:{port}/", ctx, llm
    finally:
        blocks.close()
        server.stop()
        ws.close()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    d = chromium(tmp_path_factory.mktemp("chrome"), window="1400,1400")
    yield d
    d.quit()


def set_number(d, css: str, value: str) -> None:
    box = d.find_element(By.CSS_SELECTOR, css)
    box.clear()
    box.send_keys(value)


def pick(d, elem_id: str, label: str) -> None:
    """Choose ``label`` in a gr.Radio or gr.Dropdown."""
    for lab in d.find_elements(By.CSS_SELECTOR, f"#{elem_id} label"):
        if lab.text.strip() == label:
            lab.click()
            return
    d.find_element(By.CSS_SELECTOR, f"#{elem_id} input").click()
    WebDriverWait(d, 10).until(lambda drv: drv.find_elements(By.XPATH, f"//li[contains(., '{label}')]"))
    d.find_element(By.XPATH, f"//li[contains(., '{label}')]").click()


def viser_text(d) -> str:
    d.switch_to.frame(d.find_element(By.ID, "viser-frame"))
    try:
        return d.find_element(By.TAG_NAME, "body").text
    finally:
        d.switch_to.default_content()


def progress(d) -> str:
    return text_of(d, "#ro-progress")


def open_rollout(d, url: str, view: bool = True) -> None:
    """The Rollout tab; ``view=False`` drops the 3D view's iframe, whose software-GL rendering
    in headless Chromium on a small CPU would slow every other check of the page."""
    d.get(url)
    WebDriverWait(d, 60).until(lambda drv: drv.find_elements(By.CSS_SELECTOR, "button[role=tab]"))
    open_tab(d, "Rollout")
    WebDriverWait(d, 30).until(lambda drv: drv.find_elements(By.CSS_SELECTOR, "#ro-max-steps input"))
    if not view:
        WebDriverWait(d, 30).until(lambda drv: drv.find_elements(By.ID, "viser-frame"))
        d.execute_script("document.getElementById('viser-frame').remove()")


def test_live_demo_plays_in_real_time_with_instruction_and_outcome_in_the_view(app, browser, tmp_path):
    url, ctx, _ = app
    d = browser
    open_rollout(d, url)
    WebDriverWait(d, 30).until(lambda drv: "Connected" in viser_text(drv) or "No run yet" in viser_text(drv))
    set_number(d, "#ro-max-steps input", "3")
    pick(d, "ro-speed", "1")
    texts: list[str] = []  # what the tab's poll shows, sampled beside the (slow, software-GL) browser
    sampling = threading.Event()

    def sample() -> None:
        while not sampling.is_set():
            job = ctx.runner.live
            texts.append(job.progress() if job is not None else "")
            time.sleep(0.05)

    threading.Thread(target=sample, daemon=True).start()
    d.find_element(By.ID, "ro-run").click()
    t0 = time.perf_counter()
    try:
        WebDriverWait(d, 180, poll_frequency=0.2).until(
            lambda drv: "played in" in progress(drv) or progress(drv).startswith("error")
        )
    finally:
        sampling.set()
    wall = time.perf_counter() - t0
    _shot(d, tmp_path)
    final = progress(d)
    assert not final.startswith("error"), final
    m = re.search(r"sim time ([\d.]+) s, played in ([\d.]+) s", final)
    assert m, final
    sim_s, played_s = float(m.group(1)), float(m.group(2))
    # At 1x the audience watches the whole motion: never faster than the sim.
    assert sim_s > 0.5 and played_s >= sim_s - 0.05 and wall >= sim_s, (sim_s, played_s, wall)
    print(
        f"\nplayback at 1x: sim time {sim_s:.2f} s, played in {played_s:.2f} s, Run to outcome {wall:.2f} s"
    )
    # The step counter moves with the motion (step 1, 2, 3 in turn), and the outcome is told
    # only once the playback reaches it: no jump from "step k" to SUCCESS.
    playing = [t.split(" · ")[0] for t in texts if "playing 1×" in t]
    assert {"running: step 1/3", "running: step 2/3", "running: step 3/3"} <= set(playing), sorted(set(texts))
    first_outcome = next(i for i, t in enumerate(texts) if t.startswith(("SUCCESS", "FAILED")))
    assert "running: step 3/3" in [t.split(" · ")[0] for t in texts[:first_outcome]]
    job = ctx.runner.live
    assert final.startswith(("SUCCESS", "FAILED")) and job.outcome().split(" ")[0] in final
    view = viser_text(d)
    assert job.instruction in view and job.outcome().split(":")[0] in view  # overlaid in the 3D view
    assert job.recording is not None and job.recording.is_file()  # saved under the library
    assert job.recording.parent == Path(ctx.ws.root) / "recordings"


def _shot(d, tmp_path: Path, name: str = "rollout_live") -> None:
    d.switch_to.frame(d.find_element(By.ID, "viser-frame"))
    d.execute_script(  # headless Chromium's "software WebGL" notice would cover the scene
        "document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())"
    )
    d.switch_to.default_content()
    time.sleep(0.5)
    el = d.find_element(By.ID, "ro-view")
    d.execute_script("arguments[0].scrollIntoView({block: 'start'});", el)
    el.screenshot(str(tmp_path / f"{name}.png"))
    out = os.environ.get("DR_SCREENSHOT_DIR")
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        shutil.copy(tmp_path / f"{name}.png", Path(out) / f"{name}.png")


def test_a_recorded_run_replays_with_pause_and_speed(app, browser):
    url, ctx, _ = app
    d = browser
    names = ctx.runner.recordings()
    assert names, "the previous test's run was recorded"
    open_rollout(d, url, view=False)
    pick(d, "ro-speed", "0.25")
    pick(d, "ro-recordings", names[0])
    # The recording is a second or two of sim time: on a busy machine the replay may end before
    # Pause reaches the server, and then it is replayed again (an ended replay shows no pause).
    for _ in range(3):
        d.find_element(By.ID, "ro-replay-recording").click()
        try:
            WebDriverWait(d, 30, poll_frequency=0.2).until(lambda drv: "playing 0.25×" in progress(drv))
        except TimeoutException:
            continue  # it ended before a poll showed it playing
        d.find_element(By.ID, "ro-pause").click()
        WebDriverWait(d, 30, poll_frequency=0.2).until(
            lambda drv: "paused" in progress(drv) or progress(drv).startswith("REPLAY")
        )
        if "paused" in progress(d):
            break
    assert "paused" in progress(d), f"the replay ended before Pause took effect, 3 times: {progress(d)}"
    held = progress(d)
    time.sleep(1.5)
    assert progress(d) == held  # paused: the position holds
    pick(d, "ro-speed", "4")
    WebDriverWait(d, 10).until(lambda drv: drv.find_element(By.ID, "ro-pause").text.strip() == "Play")
    d.find_element(By.ID, "ro-pause").click()
    WebDriverWait(d, 60, poll_frequency=0.2).until(lambda drv: progress(drv).startswith("REPLAY"))
    assert "played in" in progress(d) and f"Replay of {names[0]}" in ctx.runner._overlay.content


def test_stop_during_an_llm_decision_stops_at_once_and_runs_nothing(app, browser):
    url, ctx, llm = app
    d = browser
    open_rollout(d, url, view=False)
    pick(d, "ro-predictor", "sa-icl")
    set_number(d, "#ro-max-steps input", "3")
    d.find_element(By.ID, "ro-run").click()
    assert llm.in_flight.wait(timeout=120)
    d.find_element(By.ID, "ro-stop").click()
    t = time.perf_counter()
    WebDriverWait(d, 30, poll_frequency=0.1).until(
        lambda drv: progress(drv).startswith(("stopping…", "STOPPED"))
    )
    assert time.perf_counter() - t < 10  # feedback at once, not after the decision (60 s here)
    WebDriverWait(d, 60, poll_frequency=0.2).until(lambda drv: progress(drv).startswith("STOPPED"))
    assert llm.cancelled.is_set()
    job = ctx.runner.live
    assert job.steps == [] and job.result.outcome == "stopped"  # no action ran after Stop
    assert d.find_elements(By.CSS_SELECTOR, "#ro-steps tbody tr td") == [] or not any(
        c.text.strip() for c in d.find_elements(By.CSS_SELECTOR, "#ro-steps tbody td")
    )
    # The stopped run is recorded (marked stopped, no step) and selected in the list at once.
    from dr_core.rollout import RecordedTrajectory

    assert job.recording is not None and job.recording.name in ctx.runner.recordings()
    meta = RecordedTrajectory.load(job.recording).meta
    assert (meta["verdict"], meta["steps"], meta["outcome"]) == ("STOPPED", 0, "stopped")
    WebDriverWait(d, 60, poll_frequency=0.3).until(
        lambda drv: (
            drv.find_element(By.CSS_SELECTOR, "#ro-recordings input").get_attribute("value")
            == job.recording.name
        )
    )


def test_a_second_session_is_told_whose_run_the_view_shows(app, browser):
    url, ctx, _ = app
    d = browser
    first = d.current_window_handle
    d.switch_to.new_window("tab")
    try:
        open_rollout(d, url, view=False)
        live = ctx.runner.live
        WebDriverWait(d, 20, poll_frequency=0.3).until(
            lambda drv: "of another session" in text_of(drv, "#ro-view-note")
        )
        assert f"run #{live.run_id}" in text_of(d, "#ro-view-note")
        assert f"Run #{live.run_id}" in ctx.runner._overlay.content  # the view names it too
        assert "STOPPED" in ctx.runner._overlay.content  # the last run's outcome, not "stopping…"
    finally:
        d.close()
        d.switch_to.window(first)


def test_the_xarm_status_holds_the_current_state_and_a_bounded_log(app, browser):
    url, _, _ = app
    d = browser
    d.get(url)
    WebDriverWait(d, 60).until(lambda drv: drv.find_elements(By.CSS_SELECTOR, "button[role=tab]"))
    open_tab(d, "Real robot and import")
    d.find_element(By.ID, "xarm-connect").click()
    WebDriverWait(d, 30).until(lambda drv: "DRY RUN" in text_of(drv, "#xarm-status"))
    box = d.find_element(By.CSS_SELECTOR, "#xarm-actions textarea")
    box.send_keys("[[50, 40, 30, 0, 36, 36, 1], [50, 40, 20, 0, 36, 36, 0]]")
    d.find_element(By.ID, "xarm-preview").click()
    d.find_element(By.CSS_SELECTOR, "#xarm-confirm input").click()
    d.find_element(By.ID, "xarm-arm").click()
    WebDriverWait(d, 20).until(lambda drv: " armed" in text_of(drv, "#xarm-status"))
    for _ in range(3):  # events pile up...
        d.find_element(By.ID, "xarm-execute").click()
        WebDriverWait(d, 20).until(lambda drv: "done: 2 of 2" in text_of(drv, "#xarm-events"))
        time.sleep(0.3)
        d.find_element(By.ID, "xarm-stop").click()
        time.sleep(0.3)
    WebDriverWait(d, 20).until(lambda drv: "stopped" in text_of(drv, "#xarm-status"))
    status = text_of(d, "#xarm-status")
    assert status.count("stopped") == 1 and "done:" not in status, status  # ...the line does not
    d.find_element(By.ID, "xarm-connect").click()  # a new connection: a fresh state
    WebDriverWait(d, 20).until(lambda drv: "stopped" not in text_of(drv, "#xarm-status"))
    time.sleep(1.5)
    events = d.find_elements(By.CSS_SELECTOR, "#xarm-events li")
    assert 1 <= len(events) <= 8 and "connected" in events[0].text  # newest first, bounded
