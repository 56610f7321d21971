"""LeRobot import, review, accept and export in headless Chromium, on a dashboard serving a
library imported from a dense sim recording (its labels proposed by the rule annotator)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
pytest.importorskip("selenium.webdriver")

from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from dr_core.data.lerobot import LeRobotBridge  # noqa: E402
from dr_core.data.store import LibraryStore  # noqa: E402
from dr_core.decompose.importers.lerobot import LeRobotImportConfig, import_lerobot  # noqa: E402
from tests.lerobot_fixture import write_sim_dataset  # noqa: E402
from tests.ui.browser_kit import HAVE_CHROMIUM, NO_CHROMIUM, chromium, free_port, shot, text_of, wait_http  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.skipif(not HAVE_CHROMIUM, reason=NO_CHROMIUM), pytest.mark.slow]
WAIT = 180  # a busy machine answers slowly; nothing here is timed


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """(url, data root, the served library, a second recording to import)."""
    data = tmp_path_factory.mktemp("data")
    first, _ = write_sim_dataset(data / "recorded", [("put_block_in_bin", 0), ("stack_blocks", 3)])
    second, _ = write_sim_dataset(data / "more", [("put_block_in_bin", 5)])
    library = data / "library"
    assert import_lerobot(first, library, LeRobotImportConfig()).ok
    port, vport = free_port(), free_port()
    env = {**os.environ, "XDG_CACHE_HOME": str(data / "cache"), "DR_RUNS": str(data / "runs")}
    argv = [sys.executable, str(ROOT / "app.py"), "--library", str(library), "--data-root", str(data)]
    argv += ["--port", str(port), "--viser-port", str(vport), "--planner", "expert", "--encoder", "none"]
    proc = subprocess.Popen(
        argv, stdout=open(data / "app.log", "w"), stderr=subprocess.STDOUT, env=env, cwd=ROOT
    )
    try:
        wait_http(f"http://127.0.0.1:{port}/", 120)
        yield f"http://127.0.0.1:{port}/", data, library, second
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def _click(d, elem_id: str) -> None:
    el = d.find_element(By.ID, elem_id)
    d.execute_script("arguments[0].scrollIntoView({block: 'center'});", el)
    el.click()


def _type(d, css: str, text: str) -> None:
    box = d.find_element(By.CSS_SELECTOR, css)
    d.execute_script("arguments[0].scrollIntoView({block: 'center'});", box)
    box.clear()
    box.send_keys(text)


def _value(d, css: str) -> str:
    els = d.find_elements(By.CSS_SELECTOR, f"{css} textarea")
    return (els[0].get_attribute("value") or "") if els else ""


def test_import_review_accept_and_export_in_the_browser(served, tmp_path):
    url, data, library, second = served
    d = chromium(tmp_path / "chrome")
    wait = WebDriverWait(d, WAIT)
    try:
        d.get(url)
        # Review: the imported demo's labels are proposals, and say so.
        wait.until(lambda drv: "labels proposed" in text_of(drv, "#demo-header"))
        _click(d, "kf-next")
        wait.until(lambda drv: "proposed" in text_of(drv, "#kf-info") and "rules" in text_of(drv, "#kf-info"))
        # With no object positions, labels are checked against the task's recorded object names.
        wait.until(lambda drv: text_of(drv, "#label-verdict").strip() == "valid")
        assert "movable: green_block" in text_of(d, "#demo-header")
        assert "no object positions recorded" in text_of(d, "#demo-header")
        # Accept: one click marks every label of the demo reviewed.
        _click(d, "label-reviewed")
        wait.until(lambda drv: "labels reviewed" in text_of(drv, "#demo-header"))
        assert "proposed" not in text_of(d, "#kf-info")
        # Positions measured by hand make the demo usable in an ICL prompt.
        wait.until(lambda drv: "bin:" in _value(drv, "#positions-edit"))  # the task's objects to fill
        _type(d, "#positions-edit textarea", "bin: 0.4, -0.1, 0.0\ngreen_block: 0.5, 0.1, 0.02")
        _click(d, "positions-save")
        wait.until(lambda drv: "scene objects: bin, green_block" in text_of(drv, "#demo-header"))
        assert "labels reviewed" in text_of(d, "#demo-header")  # positions are not labels
        shot(d, tmp_path, "lerobot_reviewed_demo")
        # Import a second recording into a new library.
        _click(d, "lerobot")  # open the accordion
        wait.until(lambda drv: drv.find_elements(By.CSS_SELECTOR, "#lerobot-src textarea"))
        _type(d, "#lerobot-src textarea", str(second))
        _type(d, "#lerobot-out textarea", str(data / "imported"))
        _click(d, "lerobot-import")
        wait.until(lambda drv: "written to" in _value(drv, "#lerobot-report"))
        assert "imported 1 episodes" in _value(d, "#lerobot-report")
        assert (data / "imported" / "library.db").is_file()
        # Open it for review: a dashboard of its own, reached from a link here.
        _click(d, "lerobot-open")
        wait.until(lambda drv: "(started)" in text_of(drv, "#lerobot-open-link"))
        href = d.find_element(By.CSS_SELECTOR, "#lerobot-open-link a").get_attribute("href")
        assert href.startswith("http://127.0.0.1:") and not href.startswith(url), href
        here = d.current_window_handle
        d.switch_to.new_window("tab")
        d.get(href)
        title = f"library {data / 'imported'} · 1 demos"
        wait.until(lambda drv: title in " ".join(text_of(drv, "body").split()))
        wait.until(lambda drv: "labels proposed" in text_of(drv, "#demo-header"))
        assert "put the green block in the bin" in text_of(d, "#demo-header")
        shot(d, tmp_path, "lerobot_opened_for_review")
        d.close()
        d.switch_to.window(here)
        # A second click finds the running dashboard rather than starting another.
        _click(d, "lerobot-open")
        wait.until(lambda drv: "(already running)" in text_of(drv, "#lerobot-open-link"))
        assert d.find_element(By.CSS_SELECTOR, "#lerobot-open-link a").get_attribute("href") == href
        # Export this library, reviewed labels and all.
        _type(d, "#lerobot-dest textarea", str(data / "exported"))
        _click(d, "lerobot-export")
        wait.until(lambda drv: "wrote 2 episodes" in _value(drv, "#lerobot-export-report"))
        shot(d, tmp_path, "lerobot_import_export")
        # An address outside the data root is refused, and nothing is written.
        _type(d, "#lerobot-dest textarea", str(tmp_path / "outside"))
        _click(d, "lerobot-export")
        wait.until(lambda drv: "outside the folders this dashboard may use" in drv.page_source)
        assert not (tmp_path / "outside").exists()
    finally:
        d.quit()
    with LibraryStore.open(library) as store:
        reviewed = store.reviewed_ids()
        labels = {x.id: [str(s) for s in x.skills] for x in store.demos()}
    assert len(reviewed) == 1
    from dr_core.data.store import load_library
    from dr_core.recompose.prompting.icl import PromptExample

    lib = load_library(library)
    placed = next(x for x in lib.demos if x.keyframes[0].scene)
    assert placed.keyframes[0].scene["green_block"].position == (0.5, 0.1, 0.02)
    PromptExample.from_demo(placed, lib.codec)  # no longer refused for missing positions
    with LeRobotBridge() as bridge:
        info = bridge.request("open_read", root=str(data / "exported"), repo_id="local/exported")
    assert len(info["episodes"]) == 2
    assert set(info["subtasks"]) == {t for ts in labels.values() for t in ts}
