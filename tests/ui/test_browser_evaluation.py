"""The Evaluation tab's quick run with the default settings, in headless Debian Chromium.

The dashboard starts as a new user starts it: ``python app.py`` from the checkout, with no
``--library``, no ``$DR_RUNS`` and no ``--data-root`` (its own cache folder, so the shipped
library is copied there as on a first start). The quick run must write under the library's
folder, which the tab names before anything runs, select itself in the dropdown and show its
chart; a folder the dashboard may not use is refused in the status line, naming the allowed
folders, and never covers the chart or the run list with an error badge.

Screenshots: i23-2-quick-run.png, i23-2-refused-folder.png (in ``$DR_SCREENSHOT_DIR`` when set).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
pytest.importorskip("selenium.webdriver")
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from tests.ui import browser_kit  # noqa: E402
from tests.ui.browser_kit import (  # noqa: E402
    CHROMEDRIVER,
    CHROMIUM,
    free_port,
    open_tab,
    shot,
    text_of,
    wait_http,
)

ROOT = Path(__file__).resolve().parents[2]

# The fixtures of the module's one Chromium, reset for each test.
chrome, browser = browser_kit.chrome, browser_kit.browser

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
        reason="Debian chromium and chromium-driver are not installed (scripts/setup.sh test installs them)",
    ),
]


@pytest.fixture(scope="module")
def default_server(tmp_path_factory):
    """``app.py`` with the defaults a new user gets (only the planner and encoder are the cheap
    ones, and the 3D view is off); returns (url, the default library's folder)."""
    if not (ROOT / "assets" / "library" / "library.db").exists():
        pytest.skip("the shipped library is missing; build it with dr build-library")
    tmp_path = tmp_path_factory.mktemp("default-server")
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k not in ("DR_RUNS", "DR_LIBRARY", "DR_AUTH")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")  # a first start: the library is copied here
    cmd = [sys.executable, str(ROOT / "app.py"), "--port", str(port), "--viser-port", "0"]
    proc = subprocess.Popen(
        [*cmd, "--planner", "expert", "--encoder", "none"],
        stdout=open(tmp_path / "app.log", "w"),
        stderr=subprocess.STDOUT,
        env=env,
        cwd=ROOT,  # started from the checkout, whose runs/ must stay untouched
    )
    try:
        wait_http(f"http://127.0.0.1:{port}/", 240)
        yield f"http://127.0.0.1:{port}/", tmp_path / "cache" / "decompose-recompose" / "library"
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def toasts(d) -> str:
    return " / ".join(e.text for e in d.find_elements(By.CSS_SELECTOR, ".toast-body"))


def error_badges(d) -> list[str]:
    """The ids of the Evaluation tab's components that show Gradio's red error badge."""
    ids = ("eval-run", "eval-hint", "eval-table", "eval-bars", "eval-episodes", "eval-status")
    return [i for i in ids if d.find_elements(By.CSS_SELECTOR, f"#{i} .error")]


def chart_drawn(d) -> bool:
    return bool(d.find_elements(By.CSS_SELECTOR, "#eval-bars .js-plotly-plot .main-svg"))


def open_evaluation(d, wait, url: str) -> None:
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    open_tab(d, "Evaluation")
    wait.until(lambda drv: "dr eval --predictor recompose" in text_of(drv, "#eval-hint"))


def quick_run(d, wait) -> str:
    d.find_element(By.ID, "eval-quick").click()
    wait.until(
        lambda drv: status(drv).startswith(("made the quick run", "Quick run not done")) or toasts(drv)
    )
    return status(d)


def status(d) -> str:
    els = d.find_elements(By.CSS_SELECTOR, "#eval-status textarea")
    return els[0].get_attribute("value") if els else ""


def test_quick_run_with_the_defaults_writes_under_the_library_and_shows_the_run(
    default_server, browser, tmp_path
):
    url, library = default_server
    d = browser
    wait = WebDriverWait(d, 600)  # a dr eval child process on a busy 2-core machine
    repo_runs = ROOT / "runs"
    before = sorted(p.name for p in repo_runs.iterdir()) if repo_runs.is_dir() else None
    started = time.time()
    open_evaluation(d, wait, url)
    quick = library.resolve() / "runs" / "quick"
    hint = " ".join(text_of(d, "#eval-hint").split())  # code spans render as lines of their own
    assert f"in {quick}" in hint, hint  # where the button writes, said before it is pressed
    assert f"only under {library.resolve()}" in hint and "--data-root FOLDER" in hint, hint

    done = quick_run(d, wait)
    assert not toasts(d), toasts(d)
    assert done.startswith(f"made the quick run in {quick} ("), done
    wait.until(lambda drv: "recompose/cdl" in text_of(drv, "#eval-table"))
    assert d.find_element(By.CSS_SELECTOR, "#eval-run input").get_attribute("value") == str(quick)
    wait.until(chart_drawn)
    assert not error_badges(d), error_badges(d)
    assert (quick / "run.db").is_file()
    after = sorted(p.name for p in repo_runs.iterdir()) if repo_runs.is_dir() else None
    assert after == before or (
        after is not None and all((repo_runs / n).stat().st_mtime < started for n in after)
    ), f"the quick run wrote into the checkout's {repo_runs}: {after}"
    time.sleep(1)  # the plot's bars animate in
    shot(d, tmp_path, "i23-2-quick-run")


def test_a_folder_outside_the_allowed_ones_is_refused_without_hiding_the_run(
    default_server, browser, tmp_path
):
    url, library = default_server
    d = browser
    wait = WebDriverWait(d, 600)
    open_evaluation(d, wait, url)
    assert "made the quick run" in quick_run(d, wait)  # made, or found made: --resume
    wait.until(chart_drawn)
    shown = d.find_element(By.CSS_SELECTOR, "#eval-run input").get_attribute("value")

    elsewhere = tmp_path / "elsewhere"
    box = d.find_element(By.CSS_SELECTOR, "#eval-root textarea")
    box.clear()
    box.send_keys(str(elsewhere))
    refused = quick_run(d, wait)
    assert refused.startswith(f"Quick run not done: runs folder {elsewhere} is outside the folders"), refused
    assert str(library.resolve()) in refused and "--data-root FOLDER" in refused, refused
    # The toast comes with the same answer but is drawn on its own frame: wait for it.
    WebDriverWait(d, 30).until(lambda drv: "outside the folders" in toasts(drv), toasts(d))
    assert not elsewhere.exists()
    d.find_element(By.ID, "eval-refresh").click()
    wait.until(lambda drv: status(drv).startswith(f"Refresh not done: runs folder {elsewhere} is outside"))
    assert not error_badges(d), error_badges(d)
    assert chart_drawn(d) and "recompose/cdl" in text_of(d, "#eval-table")
    assert d.find_element(By.CSS_SELECTOR, "#eval-run input").get_attribute("value") == shown
    shot(d, tmp_path, "i23-2-refused-folder")
