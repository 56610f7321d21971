"""Prompt debugging in headless Chromium, on the dashboard's own embedded SmolLM2 (llama.cpp in
its worker process): a failed Retrieve clears what it made stale and says why, the reply's heat
strip shows each integer's alternatives and allowed range, and a what-if (a demo dropped)
shows the new reply beside the old one.

Screenshots: retrieval_coverage.png, retrieval_heat_strip.png and retrieval_whatif.png (in
``$DR_SCREENSHOT_DIR`` when set, e.g. docs/screenshots)."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
pytest.importorskip("selenium.webdriver")
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from tests.ui.browser_kit import CHROMEDRIVER, CHROMIUM, open_tab, text_of  # noqa: E402
from tests.ui.test_browser import browser, chrome, server  # noqa: E402, F401 - the same server and browser fixtures

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
        reason="Debian chromium and chromium-driver are not installed (scripts/setup.sh test installs them)",
    ),
]


def element_shot(d, css: str, tmp_path: Path, name: str) -> Path:
    el = d.find_element(By.CSS_SELECTOR, css)
    d.execute_script("arguments[0].scrollIntoView({block: 'start'});", el)
    time.sleep(0.5)
    path = tmp_path / f"{name}.png"
    el.screenshot(str(path))
    out = os.environ.get("DR_SCREENSHOT_DIR")
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(out) / f"{name}.png")
    return path


def set_text(d, css: str, text: str) -> None:
    box = d.find_element(By.CSS_SELECTOR, css)
    box.clear()
    box.send_keys(text)


def click(d, elem_id: str) -> None:
    el = d.find_element(By.ID, elem_id)
    d.execute_script("arguments[0].scrollIntoView({block: 'center'});", el)
    el.click()


def test_failed_retrieve_heat_strip_and_what_if(server, browser, tmp_path):  # noqa: F811
    try:
        _walk_through(server[0], browser, tmp_path)
    except Exception:
        browser.save_screenshot(str(tmp_path / "failure.png"))  # what the page showed
        raise


def few_demos(url: str) -> None:
    """3 demos in the prompt (k_sim 2, k_cov 1) through the Settings tab's endpoint: the
    default 20 make a ~8k-token prompt, minutes for SmolLM2 on a busy 2-core CPU."""
    from gradio_client import Client

    from dr_core.config import RetrievalConfig

    r = RetrievalConfig()
    c = Client(url, verbose=False)
    out = c.predict(r.alpha, r.lam, r.beta, r.gamma, 2, 1, r.gap_only, api_name="/apply_hyperparameters")
    assert "k_sim=2" in out, out


def _walk_through(url: str, d, tmp_path: Path) -> None:
    few_demos(url)
    wait = WebDriverWait(d, 90)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    open_tab(d, "Retrieval and prompt")
    click(d, "ret-load")
    # The scene's title (the first env of the process takes a while on a busy CPU).
    WebDriverWait(d, 240).until(lambda drv: "seed 0, variation" in drv.find_element(By.TAG_NAME, "body").text)
    click(d, "ret-plan")
    plan_box = "#ret-plan-text textarea"
    wait.until(lambda drv: drv.find_element(By.CSS_SELECTOR, plan_box).get_attribute("value").strip())
    plan = d.find_element(By.CSS_SELECTOR, plan_box).get_attribute("value")
    click(d, "ret-rank")
    wait.until(lambda drv: "dynamic" in text_of(drv, "#ret-ranking"))

    # A bad edit: Retrieve fails, says so beside the button, and Build prompt refuses.
    set_text(d, plan_box, "Jump[a]")
    click(d, "ret-rank")
    wait.until(lambda drv: "Retrieve failed" in text_of(drv, "#ret-rank-status"))
    assert "plan step 1" in text_of(d, "#ret-rank-status")
    assert "dynamic" not in text_of(d, "#ret-ranking")  # the stale ranking is cleared
    click(d, "ret-prompt")
    wait.until(lambda drv: "the last Retrieve failed" in drv.find_element(By.TAG_NAME, "body").text)
    assert "You control" not in d.find_element(By.CSS_SELECTOR, "#ret-prompt-text").text

    set_text(d, plan_box, plan)
    click(d, "ret-rank")
    wait.until(lambda drv: not text_of(drv, "#ret-rank-status").strip())
    # The coverage view says which gap tokens no library demo holds (why a gap stays open).
    wait.until(lambda drv: "gap tokens in no library demo" in text_of(drv, "#ret-coverage"))
    element_shot(d, "#ret-coverage", tmp_path, "retrieval_coverage")
    click(d, "ret-prompt")
    wait.until(lambda drv: "You control" in drv.find_element(By.CSS_SELECTOR, "#ret-prompt-text").text)

    # The reply's heat strip, from the real model's token probabilities.
    click(d, "ret-llm")
    WebDriverWait(d, 600).until(lambda drv: "allowed -99..99" in text_of(drv, "#ret-heat"))
    heat = text_of(d, "#ret-heat")
    assert "grammar: " in heat and "%" in heat, heat[:500]
    cells = d.find_elements(By.CSS_SELECTOR, "#ret-heat span.int")
    assert len(cells) >= 7 and all(c.get_attribute("style").startswith("background") for c in cells)
    element_shot(d, "#ret-heat", tmp_path, "retrieval_heat_strip")

    # What if demo 1 were not in the prompt?
    user_box = "#ret-whatif-user textarea"
    before = d.find_element(By.CSS_SELECTOR, user_box).get_attribute("value")
    assert len(before) > 100
    boxes = d.find_elements(By.CSS_SELECTOR, "#ret-whatif-drop label")
    assert boxes and boxes[0].text.strip() == "demo 1"
    boxes[0].click()
    wait.until(
        lambda drv: 0 < len(drv.find_element(By.CSS_SELECTOR, user_box).get_attribute("value")) < len(before)
    )
    click(d, "ret-whatif-run")
    WebDriverWait(d, 480).until(lambda drv: "allowed -99..99" in text_of(drv, "#ret-whatif-after"))
    assert "before the edit" in text_of(d, "#ret-whatif-before") and "allowed -99..99" in text_of(
        d, "#ret-whatif-before"
    )
    summary = text_of(d, "#ret-whatif-summary")
    assert "changed" in summary or "Same action integers" in summary, summary
    d.execute_script("document.querySelector('#ret-whatif-run').scrollIntoView({block: 'start'});")
    time.sleep(0.5)
    d.save_screenshot(str(tmp_path / "retrieval_whatif.png"))
    out = os.environ.get("DR_SCREENSHOT_DIR")
    if out:
        shutil.copy(tmp_path / "retrieval_whatif.png", Path(out) / "retrieval_whatif.png")
