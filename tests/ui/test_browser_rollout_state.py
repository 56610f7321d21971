"""The live rollout stays in step with the page, shows the arm from its first frame, says when
the sim is slower than real time, stops inside a step, and lists every recorded run, checked in
headless Debian Chromium against the real dashboard (real Gradio, viser and MuJoCo).

A busy machine is stood in for by a controller tick hook that sleeps (each tick is 20 ms of sim
time), and a step that crawls by a longer sleep from a given step on: the test then knows, with
no timing in its assertions, that the sim is slower than real time and where the episode is.
The dashboard, its scripted 7B stand-in (thinks until cancelled) and the browser are those of
test_browser_rollout. The 3D view's overlay is read where every browser gets it from (the viser
server's markdown), and the view is photographed in a browser of its own (see view_shot). With
``$DR_SCREENSHOT_DIR`` set the screenshots land there.
"""

from __future__ import annotations

import contextlib
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
pytest.importorskip("viser")
pytest.importorskip("selenium.webdriver")
from selenium.common.exceptions import TimeoutException  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402
from urllib3.exceptions import ReadTimeoutError  # noqa: E402

from tests.ui.browser_kit import CHROMEDRIVER, CHROMIUM, chromium, shot  # noqa: E402
from tests.ui.test_browser_rollout import (  # noqa: E402, F401 - the fixtures and page helpers
    app,
    browser,
    open_rollout,
    pick,
    progress,
    set_number,
)

pytestmark = [
    pytest.mark.skipif(
        not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
        reason="Debian chromium and chromium-driver are not installed (bash scripts/setup.sh test installs "
        "them)",
    ),
    pytest.mark.slow,
]

TICK_SIM_S = 0.02  # one control tick of the suite (10 substeps of 2 ms)


class BusySim:
    """Every control tick also takes ``tick_s`` of wall time (so the sim runs at most
    TICK_SIM_S / tick_s x real time); from env step ``crawl_from`` on, ``crawl_s``, and after
    ``hold_after`` ticks there the step holds (no tick returns) until :meth:`release` or Stop:
    the test then knows where the episode is, however slow the machine."""

    def __init__(self, stopped):
        self.tick_s, self.crawl_from, self.crawl_s = 0.0, None, 0.05
        self.hold_after: int | None = None
        self.stopped = stopped  # () -> bool: the live run's Stop was pressed
        self.crawling = threading.Event()  # the episode reached step crawl_from
        self.holding = threading.Event()  # ...and holds there
        self.released = threading.Event()
        self.crawled = 0

    def release(self) -> None:
        self.crawl_from = None
        self.released.set()

    def hook(self, env):
        def tick(*_):
            if self.crawl_from is None or env.steps_taken < self.crawl_from:
                time.sleep(self.tick_s)
                return
            self.crawling.set()
            self.crawled += 1
            if self.hold_after is not None and self.crawled > self.hold_after:
                self.holding.set()
                while not (self.released.is_set() or self.stopped()):
                    time.sleep(0.05)
            time.sleep(self.crawl_s)

        return tick


@pytest.fixture
def busy(app, monkeypatch):  # noqa: F811
    """Runs started from now on get a BusySim (the test sets its knobs)."""
    _, ctx, _ = app
    sim = BusySim(lambda: ctx.runner.live is not None and ctx.runner.live.stop.is_set())
    make = ctx.ws.make_env

    def make_env(*args, **kwargs):
        env = make(*args, **kwargs)
        if hasattr(env, "controller"):
            env.controller.hooks.append(sim.hook(env))
        return env

    monkeypatch.setattr(ctx.ws, "make_env", make_env)
    yield sim
    sim.release()


def wait_for(what, timeout: float = 180.0, every: float = 0.1):
    """``what()`` once it is truthy (a server-side condition), else fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = what()
        if got:
            return got
        time.sleep(every)
    raise AssertionError(f"not within {timeout} s: {what.__doc__ or what}")


def reading(text: str) -> tuple[str, str]:
    """(the step shown, the sim's stage) in a status line or an overlay."""
    step = re.search(r"step \d+/\d+", text)
    stage = re.search(r"sim: (deciding|executing) step \d+", text)
    return (step.group(0) if step else "", stage.group(0) if stage else "")


def overlay(ctx) -> str:
    """The 3D view's overlay as the server sends it to every browser (reading it through the
    iframe takes minutes on a busy machine, where headless Chromium renders WebGL in software)."""
    return ctx.runner._overlay.content


def view_shot(ctx, tmp_path: Path, name: str) -> None:
    """A screenshot of the 3D view as any browser shows it, taken in a browser of its own: on a
    busy machine headless Chromium draws WebGL in software in its GPU process, which then holds
    up every other page of that browser (the dashboard's pages here open without the view)."""
    before = set(ctx.runner.server.get_clients())
    d = chromium(tmp_path / f"{name}-chrome", window="1300,700")
    try:
        d.set_page_load_timeout(300)
        d.get(ctx.viser_url)
        wait_for(lambda: set(ctx.runner.server.get_clients()) - before, timeout=300)  # connected
        time.sleep(10)  # software WebGL draws the scene (a pause before the picture, not a check)
        with contextlib.suppress(TimeoutException, ReadTimeoutError):  # its notice would cover the scene
            d.execute_script(
                "document.querySelectorAll('.mantine-Notification-closeButton').forEach(b => b.click())"
            )
        for _ in range(3):  # a frame may take longer than one command's two minutes to composite
            try:
                shot(d, tmp_path, name)
                break
            except (TimeoutException, ReadTimeoutError):
                continue
    finally:
        d.quit()


def reset_poses(ws, job) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every body's pose after the job's reset (its task, seed and variation), by viser name."""
    env = ws.make_env(job.task, render=False)
    try:
        env.reset(seed=job.seed, variation=job.variation)
        m, data = env.sim.model, env.sim.data
        return {
            m.body(b).name.replace("/", "_"): (data.xpos[b].copy(), data.xquat[b].copy())
            for b in range(m.nbody)
        }
    finally:
        env.close()


class LongThinkingLLM:
    """ThinkingLLM that thinks for up to ten minutes (a page on a busy machine is slow)."""

    def __new__(cls):
        from dr_core.llm.base import BaseClient
        from dr_core.llm.exceptions import LLMCancelledError

        class _Client(BaseClient):
            name, model = "slow", "thinking"

            def __init__(self):
                super().__init__()
                self.in_flight, self.cancelled = threading.Event(), threading.Event()

            def _generate(self, messages, settings, constraint):
                self.in_flight.set()
                self.cancelled.wait(timeout=600)
                raise LLMCancelledError("slow (thinking): request cancelled")

            def cancel(self, thread: int | None = None) -> bool:
                running = self.in_flight.is_set() and not self.cancelled.is_set()
                self.cancelled.set()
                return running

        return _Client()


def recordings_value(d) -> str:
    els = d.find_elements(By.CSS_SELECTOR, "#ro-recordings input")
    return els[0].get_attribute("value") if els else ""


def listed_recordings(d) -> list[str]:
    """The recorded-runs list as the page offers it (opened, read, closed)."""
    d.find_element(By.CSS_SELECTOR, "#ro-recordings input").click()
    option = "#ro-recordings [role=option]"
    WebDriverWait(d, 60).until(lambda drv: drv.find_elements(By.CSS_SELECTOR, option))
    names = [li.text.replace("✓", "").strip() for li in d.find_elements(By.CSS_SELECTOR, option)]
    d.find_element(By.ID, "ro-progress").click()  # closes the list
    return names


def test_the_arm_is_drawn_at_its_start_pose_before_the_first_step(app, browser, tmp_path):  # noqa: F811
    url, ctx, llm = app
    d = browser
    thinker = LongThinkingLLM()  # the first decision lasts until Stop, however slow the page is
    ctx.ws.use_llm(thinker)
    try:
        open_rollout(d, url, view=False)
        pick(d, "ro-predictor", "sa-icl")
        set_number(d, "#ro-max-steps input", "3")
        d.find_element(By.ID, "ro-run").click()
        assert thinker.in_flight.wait(timeout=180)
        job = ctx.runner.live
        assert job.steps == []
        # What viser sends every browser: each arm link where the reset put it (not at the origin).
        poses, start = job._scene.body_poses(), reset_poses(ctx.ws, job)
        links = sorted(n for n in poses if "link" in n)
        assert len(links) >= 8, sorted(poses)
        for name in links:
            assert np.allclose(poses[name][0], start[name][0], atol=1e-4), (name, poses[name], start[name])
            assert np.allclose(poses[name][1], start[name][1], atol=1e-4), (name, poses[name], start[name])
        assert max(poses[n][0][2] for n in links) > 0.3  # the arm stands up over its base
        # The page and the view's overlay tell the same: no step yet, deciding step 1.
        WebDriverWait(d, 180, poll_frequency=0.5).until(
            lambda drv: reading(progress(drv)) == ("step 0/3", "sim: deciding step 1")
        )
        assert reading(overlay(ctx)) == ("step 0/3", "sim: deciding step 1"), overlay(ctx)
        shot(d, tmp_path, "i23-4-page-before-first-step")
        view_shot(ctx, tmp_path, "i23-4-arm-before-first-step")
        d.find_element(By.ID, "ro-stop").click()
        WebDriverWait(d, 120, poll_frequency=0.2).until(lambda drv: progress(drv).startswith("STOPPED"))
        assert job.result.outcome == "stopped" and job.steps == [] and thinker.cancelled.is_set()
    finally:
        thinker.cancel()
        ctx.ws.use_llm(llm)


def test_the_page_and_the_view_agree_and_say_the_sim_is_slower_than_real_time(app, browser, busy, tmp_path):  # noqa: F811
    url, ctx, _ = app
    d = browser
    busy.tick_s, busy.crawl_from, busy.crawl_s, busy.hold_after = 0.05, 2, 0.05, 4  # <= 0.4x real time
    open_rollout(d, url, view=False)
    pick(d, "ro-predictor", "recompose")
    set_number(d, "#ro-max-steps input", "3")
    pick(d, "ro-speed", "1")
    d.find_element(By.ID, "ro-run").click()
    assert busy.holding.wait(timeout=240)
    # Step 2 holds until the test lets it go, so the view waits on its first frames: the page
    # and the overlay must come to tell the same step and stage, and both say how slow the sim is.
    WebDriverWait(d, 240, poll_frequency=0.5).until(
        lambda drv: reading(progress(drv)) == ("step 2/3", "sim: executing step 2")
    )
    assert reading(overlay(ctx)) == ("step 2/3", "sim: executing step 2"), overlay(ctx)
    page = progress(d)
    factor = re.search(r"sim running at ([\d.]+)× real time", page)
    assert factor and 0 < float(factor.group(1)) <= TICK_SIM_S / busy.tick_s + 0.01, page
    assert re.search(r"sim running at [\d.]+× real time", overlay(ctx)), overlay(ctx)
    shot(d, tmp_path, "i23-4-page-in-step")
    view_shot(ctx, tmp_path, "i23-4-view-in-step")
    busy.release()  # the rest runs at the busy pace
    WebDriverWait(d, 300, poll_frequency=0.5).until(
        lambda drv: progress(drv).startswith(("SUCCESS", "FAILED"))
    )
    final = progress(d)
    outcome = final.split(" · ")[0]
    assert re.search(r"sim ran at [\d.]+× real time", final), final
    assert ctx.runner.live.outcome() == outcome and f"**{outcome}**" in overlay(ctx), overlay(ctx)


def test_stop_ends_the_step_in_progress_and_the_run_is_recorded(app, browser, busy, tmp_path):  # noqa: F811
    url, ctx, _ = app
    d = browser
    busy.crawl_from, busy.hold_after = 2, 2  # step 2 holds until Stop
    open_rollout(d, url, view=False)
    pick(d, "ro-predictor", "recompose")
    set_number(d, "#ro-max-steps input", "4")
    d.find_element(By.ID, "ro-run").click()
    assert busy.holding.wait(timeout=240)
    job = ctx.runner.live
    d.find_element(By.ID, "ro-stop").click()
    WebDriverWait(d, 180, poll_frequency=0.2).until(lambda drv: progress(drv).startswith("STOPPED"))
    # Stop took effect inside step 2: its motion was cut, not run to its end.
    assert job.result.outcome == "stopped" and len(job.steps) == 1, job.result.reason
    assert "during step 2" in job.result.reason
    # The stopped run is saved (marked stopped, with the step it ran) and listed at once,
    # selected, ready to replay.
    assert job.recording is not None and job.recording.is_file()
    from dr_core.rollout import RecordedTrajectory

    meta = RecordedTrajectory.load(job.recording).meta
    assert meta["verdict"] == "STOPPED" and meta["steps"] == 1 and meta["outcome"] == "stopped"
    WebDriverWait(d, 60, poll_frequency=0.3).until(lambda drv: recordings_value(drv) == job.recording.name)
    assert job.recording.name in listed_recordings(d)
    shot(d, tmp_path, "i23-10-stopped-and-recorded")


def test_a_fresh_page_lists_the_recorded_runs(app, browser, tmp_path):  # noqa: F811
    url, ctx, _ = app
    d = browser
    if not ctx.runner.recordings():  # run alone: make one
        job = ctx.runner.start("put_block_on_plate", 0, "recompose", max_steps=1)
        wait_for(lambda: not job.running and job.recording is not None)
    names = ctx.runner.recordings()
    open_rollout(d, url, view=False)
    # Filled on load, without opening the list: the newest run is selected.
    WebDriverWait(d, 60, poll_frequency=0.3).until(lambda drv: recordings_value(drv) == names[0])
    assert listed_recordings(d) == names
    shot(d, tmp_path, "i23-6c-recordings-on-load")
