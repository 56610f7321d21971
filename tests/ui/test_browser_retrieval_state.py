"""The Retrieval tab follows the selection, shows each slow step's stage, and lays out its heat
strips, in headless Chromium.

- A new scene clears the old scene's S_hat, ranking, prompt and reply, and Retrieve then needs
  the new scene's plan; a task picked without Load scene marks what was computed as stale.
  (The dashboard's own embedded SmolLM2, as tests/ui/test_browser_prompt_debug.py.)
- Run LLM says which stage it is in while the model works, and Stop ends the request. (An
  in-process dashboard whose model thinks until it is cancelled, so the stage is on the page
  for as long as the test looks.)
- The heat strip explains its token pieces ("2…", "-…"), and the what-if strips stay inside
  their boxes.

Screenshots: i23-1-*, i23-3-* and i23-8-* (in ``$DR_SCREENSHOT_DIR`` when set).
"""

from __future__ import annotations

import re
import shutil
import sqlite3
import threading
from pathlib import Path

import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
pytest.importorskip("selenium.webdriver")
from selenium.common.exceptions import TimeoutException  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from tests.ui import conftest as _conf  # noqa: E402
from tests.ui.browser_kit import HAVE_CHROMIUM, NO_CHROMIUM, free_port, open_tab, shot, text_of  # noqa: E402
from tests.ui.test_browser import browser, chrome, pick, server  # noqa: E402, F401 - the same server and browser fixtures
from tests.ui.test_browser_prompt_debug import click, few_demos  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not HAVE_CHROMIUM, reason=NO_CHROMIUM)]

PLAN_BOX = "#ret-plan-text textarea"


def until(d, timeout: float, cond, what: str, poll: float = 0.5) -> None:
    """Wait for ``cond(d)``; on a timeout fail with ``what`` (what the page never showed)."""
    try:
        WebDriverWait(d, timeout, poll_frequency=poll).until(cond)
    except TimeoutException:
        raise AssertionError(f"after {timeout:.0f} s: {what}") from None


def body(d) -> str:
    return d.find_element(By.TAG_NAME, "body").text


def title(d) -> str:
    """The scene's title from its task on: "task turn_tap , seed 0, variation 1)"."""
    text = " ".join(text_of(d, "#ret-title").split())
    return text[text.find("(task ") + 1 :]


def plan_box(d) -> str:
    return d.find_element(By.CSS_SELECTOR, PLAN_BOX).get_attribute("value")


def open_retrieval(d, url: str) -> None:
    d.get(url)
    WebDriverWait(d, 120).until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    open_tab(d, "Retrieval and prompt")


def load(d, task: str) -> None:
    pick(d, WebDriverWait(d, 30), "ret-task", task)
    click(d, "ret-load")
    # The scene's title (the first env of the process takes minutes on a busy CPU).
    WebDriverWait(d, 480).until(lambda drv: title(drv).startswith(f"task {task} , seed 0, variation"))


def plan_and_rank(d) -> str:
    old = plan_box(d)
    click(d, "ret-plan")
    WebDriverWait(d, 240).until(lambda drv: plan_box(drv).strip() and plan_box(drv) != old)
    click(d, "ret-rank")
    WebDriverWait(d, 240).until(lambda drv: "dynamic" in text_of(drv, "#ret-ranking"))
    return plan_box(d)


def coverage(d) -> str:
    """The coverage view's JSON as the page shows it (its label left out)."""
    return text_of(d, "#ret-coverage").split("gap tokens no demo holds", 1)[-1]


def test_a_new_scene_clears_the_old_plan_ranking_prompt_and_reply(server, browser, tmp_path):  # noqa: F811
    try:
        _new_scene(server[0], browser, tmp_path)
    except Exception:
        browser.save_screenshot(str(tmp_path / "failure.png"))  # what the page showed
        raise


def _new_scene(url: str, d, tmp_path: Path) -> None:
    few_demos(url)
    open_retrieval(d, url)
    load(d, "turn_tap")
    old_plan = plan_and_rank(d)
    old_coverage = coverage(d)
    click(d, "ret-prompt")
    WebDriverWait(d, 240).until(lambda drv: "You control" in text_of(drv, "#ret-prompt-text"))
    click(d, "ret-llm")
    WebDriverWait(d, 600).until(lambda drv: "allowed -99..99" in text_of(drv, "#ret-heat"))
    assert d.find_element(By.CSS_SELECTOR, "#ret-reply textarea").get_attribute("value").strip()

    # Another scene: nothing the old one derived stays, and Retrieve needs this scene's plan.
    load(d, "put_toilet_roll_on_stand")
    assert plan_box(d) == "", f"S_hat still holds turn_tap's plan: {plan_box(d)!r}"
    note = text_of(d, "#ret-plan-note")
    assert "no plan for put_toilet_roll_on_stand seed 0" in note and "LLM planner" not in note, note
    assert "dynamic" not in text_of(d, "#ret-ranking"), "turn_tap's ranking is still on the page"
    assert "You control" not in text_of(d, "#ret-prompt-text"), "turn_tap's prompt is still on the page"
    assert d.find_element(By.CSS_SELECTOR, "#ret-reply textarea").get_attribute("value") == ""
    assert "run the LLM to see its token probabilities" in text_of(d, "#ret-heat")
    until(
        d,
        60,
        lambda drv: "cleared the S_hat, ranking, prompt and reply of turn_tap" in text_of(drv, "#ret-state"),
        "the page never said what Load scene cleared",
    )
    shot(d, tmp_path, "i23-1-new-scene-cleared")
    click(d, "ret-rank")
    until(
        d,
        120,
        lambda drv: "no plan for put_toilet_roll_on_stand seed 0" in text_of(drv, "#ret-rank-status"),
        "Retrieve did not refuse to rank without the new scene's plan",
    )
    assert "dynamic" not in text_of(d, "#ret-ranking")  # no ranking from turn_tap's plan
    shot(d, tmp_path, "i23-1-retrieve-needs-a-plan")
    new_plan = plan_and_rank(d)
    assert new_plan != old_plan and coverage(d) != old_coverage

    # The task picked again without Load scene: what was computed is marked as not matching.
    pick(d, WebDriverWait(d, 30), "ret-task", "turn_tap")
    until(
        d,
        60,
        lambda drv: "press Load scene" in text_of(drv, "#ret-state"),
        "the page never said the selection is not the loaded scene",
    )
    assert "the selection is now turn_tap seed 0" in text_of(d, "#ret-state")
    assert "Stale S_hat" in text_of(d, "#ret-plan-note")
    assert "Stale ranking" in text_of(d, "#ret-rank-status")
    assert "STALE" in text_of(d, "#ret-ranking")  # the panel's own label
    click(d, "ret-rank")
    WebDriverWait(d, 120).until(
        lambda drv: "the loaded scene is put_toilet_roll_on_stand seed 0" in text_of(drv, "#ret-rank-status")
    )
    shot(d, tmp_path, "i23-1-selection-not-loaded")


# -- stages and Stop, on a model that thinks until it is cancelled ---------------------------------


class ThinkingLLM:
    """A model that thinks until cancelled (what WorkerLLM.cancel does to its worker)."""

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
                # Decodes a token every 0.2 s, reporting its count as a backend's loop does.
                self.in_flight.set()
                n = 0
                while not self.cancelled.wait(timeout=0.2) and n < 1500:
                    n += 1
                    self._decoded(min(n, settings.max_new_tokens), settings.max_new_tokens)
                self._decoded(-1, settings.max_new_tokens)
                raise LLMCancelledError("slow (thinking): request cancelled")

            def cancel(self, thread: int | None = None) -> bool:
                running = self.in_flight.is_set() and not self.cancelled.is_set()
                self.cancelled.set()
                return running

        return _Client()


@pytest.fixture(scope="module")
def thinking_app(tmp_path_factory):
    from dr_core.run_config import RunConfig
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
    ctx = UIContext(ws=ws)
    blocks = build_app(ctx)
    port = free_port()
    blocks.launch(
        server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True, **launch_kwargs(ctx)
    )
    try:
        yield f"http://127.0.0.1:{port}/", llm
    finally:
        blocks.close()
        ws.close()


def test_run_llm_shows_its_stage_and_stop_cancels_the_request(thinking_app, browser, tmp_path):  # noqa: F811
    url, llm = thinking_app
    d = browser
    open_retrieval(d, url)
    click(d, "ret-load")
    WebDriverWait(d, 240).until(lambda drv: "seed 0, variation" in text_of(drv, "#ret-title"))
    plan_and_rank(d)
    click(d, "ret-prompt")
    WebDriverWait(d, 240).until(lambda drv: "You control" in text_of(drv, "#ret-prompt-text"))
    click(d, "ret-llm")
    assert llm.in_flight.wait(timeout=240)
    # While the model works, the page says what it is doing (not only a spinner).
    until(
        d,
        60,
        lambda drv: "asking slow (thinking)" in body(drv),
        "while the model worked the page showed no stage (only a spinner)",
        poll=0.2,
    )
    # ...and, once it decodes, how far it got.
    until(
        d,
        60,
        lambda drv: re.search(r"decoded \d+ of at most \d+ tokens", text_of(drv, "#ret-llm-status")),
        "while the model decoded the page showed no token count",
        poll=0.2,
    )
    line = text_of(d, "#ret-llm-status")
    assert line.startswith("Run LLM (running) · asking slow (thinking): prefill of") and line.endswith(
        " s"
    ), line
    d.execute_script("document.querySelector('#ret-llm').scrollIntoView({block: 'center'});")
    shot(d, tmp_path, "i23-3-run-llm-stage")
    click(d, "ret-llm-stop")
    WebDriverWait(d, 60).until(lambda drv: "Stopped" in text_of(drv, "#ret-llm-status"))
    assert llm.cancelled.is_set()
    assert "Run LLM" in text_of(d, "#ret-llm-status") and "asking slow (thinking)" in text_of(
        d, "#ret-llm-status"
    )
    assert d.find_element(By.CSS_SELECTOR, "#ret-reply textarea").get_attribute("value") == ""
    shot(d, tmp_path, "i23-3-stopped")


# -- the heat strip: its legend, and what-if strips that stay in their boxes -----------------------


def overflow(d, css: str) -> tuple[int, int]:
    return tuple(
        d.execute_script(f"const e = document.querySelector({css!r}); return [e.scrollWidth, e.clientWidth];")
    )


def test_the_heat_strip_explains_token_pieces_and_the_what_if_fits(server, browser, tmp_path):  # noqa: F811
    url, _ = server
    d = browser
    few_demos(url)
    open_retrieval(d, url)
    click(d, "ret-load")
    WebDriverWait(d, 240).until(lambda drv: "seed 0, variation" in text_of(drv, "#ret-title"))
    plan_and_rank(d)
    click(d, "ret-prompt")
    WebDriverWait(d, 240).until(lambda drv: "You control" in text_of(drv, "#ret-prompt-text"))
    click(d, "ret-llm")
    WebDriverWait(d, 600).until(lambda drv: "allowed -99..99" in text_of(drv, "#ret-heat"))
    heat = text_of(d, "#ret-heat")
    assert "a number that starts with 2 whose remaining digits were never decoded" in heat, heat[:600]
    assert "the start of a negative offset" in heat
    boxes = d.find_elements(By.CSS_SELECTOR, "#ret-whatif-drop label")
    assert boxes and boxes[0].text.strip() == "demo 1"
    boxes[0].click()
    click(d, "ret-whatif-run")
    WebDriverWait(d, 600).until(lambda drv: "allowed -99..99" in text_of(drv, "#ret-whatif-after"))
    for css in ("#ret-whatif-before", "#ret-whatif-after"):
        wide, box = overflow(d, css)
        assert wide <= box, f"{css} overflows sideways: scrollWidth {wide} > clientWidth {box}"
    wide, box = overflow(d, "html")
    assert wide <= box, f"the page scrolls sideways: {wide} > {box}"
    d.execute_script("document.querySelector('#ret-whatif-summary').scrollIntoView({block: 'start'});")
    shot(d, tmp_path, "i23-8-whatif-fits")
    d.execute_script("document.querySelector('#ret-heat').scrollIntoView({block: 'start'});")
    shot(d, tmp_path, "i23-8-heat-legend")
