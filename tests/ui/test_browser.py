"""One real-browser pass over the dashboard in headless Debian Chromium.

Opens the page, edits a label, saves, reloads and sees it persisted, runs a short rollout and
checks the embedded viser view connected. Screenshots of each tab land in the test's tmp dir
(and in ``$DR_SCREENSHOT_DIR`` when set).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
webdriver = pytest.importorskip("selenium.webdriver")
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support import expected_conditions as EC  # noqa: E402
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
    pytest.mark.skipif(
        not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
        reason="Debian chromium and chromium-driver are not installed "
        "(bash scripts/setup.sh test installs them)",
    ),
    pytest.mark.slow,  # a headless browser per module, and pages that load the models
]


def copy_library(dst: Path) -> Path:
    """A private copy of the shipped library (as conftest's library_dir, for a module)."""
    import sqlite3

    SHIPPED = ROOT / "assets" / "library"
    if not (SHIPPED / "library.db").exists():
        pytest.skip("the shipped library is missing; build it with dr build-library")
    shutil.copytree(SHIPPED, dst, ignore=shutil.ignore_patterns("*.db*", "features"))
    src, out = sqlite3.connect(SHIPPED / "library.db"), sqlite3.connect(dst / "library.db")
    src.backup(out)  # through SQLite, so a concurrent writer's WAL is included
    src.close()
    out.close()
    return dst


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """One dashboard for the whole module (starting one costs tens of seconds)."""
    tmp_path = tmp_path_factory.mktemp("server")
    library_dir = copy_library(tmp_path / "library")
    port, vport = free_port(), free_port()
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"), "DR_RUNS": str(tmp_path / "runs")}
    proc = subprocess.Popen(
        [
            sys.executable,
            str(ROOT / "app.py"),
            "--library",
            str(library_dir),
            "--port",
            str(port),
            "--viser-port",
            str(vport),
            "--planner",
            "expert",
            "--encoder",
            "none",
        ],
        stdout=open(tmp_path / "app.log", "w"),
        stderr=subprocess.STDOUT,
        env=env,
        cwd=ROOT,
    )
    try:
        wait_http(f"http://127.0.0.1:{port}/", 120)
        yield f"http://127.0.0.1:{port}/", library_dir
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def test_label_edit_persists_and_rollout_runs(server, browser, tmp_path):
    url, library = server
    d = browser
    wait = WebDriverWait(d, 60)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    box = d.find_element(By.CSS_SELECTOR, "#label-edit textarea")
    from dr_core.data.store import LibraryStore

    with LibraryStore.open(library) as store:
        demo = next(iter(store.demos()))
    other = next(o for o in sorted(demo.keyframes[0].scene) if o not in demo.skills[0].objects)
    new_label = f"Reach[{other}]"
    box.clear()
    box.send_keys("Fly[x]")
    wait.until(lambda drv: "unknown verb" in text_of(drv, "#label-verdict"))  # live validation
    box.clear()
    box.send_keys(new_label)
    wait.until(lambda drv: "valid" == text_of(drv, "#label-verdict").strip())
    shot(d, tmp_path, "library")
    d.find_element(By.ID, "label-save").click()
    wait.until(lambda drv: "saved segment 1" in text_of(drv, "#label-status"))

    d.refresh()  # a new page: what it shows comes from the store
    wait.until(EC.presence_of_element_located((By.CSS_SELECTOR, "#label-edit textarea")))
    wait.until(
        lambda drv: (
            drv.find_element(By.CSS_SELECTOR, "#label-edit textarea").get_attribute("value") == new_label
        )
    )

    open_tab(d, "Retrieval and prompt")
    time.sleep(1)
    shot(d, tmp_path, "retrieval")

    open_tab(d, "Rollout")
    steps = wait.until(EC.presence_of_element_located((By.CSS_SELECTOR, "#ro-max-steps input")))
    steps.clear()
    steps.send_keys("2")
    d.find_element(By.ID, "ro-run").click()
    WebDriverWait(d, 180).until(
        lambda drv: text_of(drv, "#ro-progress").startswith(("SUCCESS", "FAILED", "error"))
    )
    assert not text_of(d, "#ro-progress").startswith("error"), text_of(d, "#ro-progress")
    shot(d, tmp_path, "rollout")
    frame = d.find_element(By.ID, "viser-frame")
    d.switch_to.frame(frame)
    WebDriverWait(d, 30).until(lambda drv: "Connected" in drv.find_element(By.TAG_NAME, "body").text)
    d.switch_to.default_content()
    # The view is up: drop it, since headless Chromium draws its WebGL in software, which holds
    # up every later step of this page on a busy machine.
    d.execute_script("document.getElementById('viser-frame').remove()")

    open_tab(d, "Real robot and import")
    d.find_element(By.ID, "xarm-connect").click()  # empty IP: an offline dry run
    WebDriverWait(d, 30).until(lambda drv: "DRY RUN" in text_of(drv, "#xarm-status"))
    shot(d, tmp_path, "robot")

    open_tab(d, "Settings")
    time.sleep(1)
    shot(d, tmp_path, "settings")


def test_library_tab_shows_the_rlbench_cameras_at_a_keyframe(server, browser, tmp_path):
    """The keyframe view shows the display render of the chosen camera and a strip of all five;
    the screenshot (library_keyframe.png) shows the objects and the gripper mid-task."""
    from PIL import Image

    url, _ = server
    d = browser
    wait = WebDriverWait(d, 60)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))

    def src() -> str:
        imgs = d.find_elements(By.CSS_SELECTOR, "#kf-image img")
        return imgs[0].get_attribute("src") if imgs else ""

    def pick_camera(name: str) -> None:
        for label in d.find_elements(By.CSS_SELECTOR, "#kf-camera label"):
            if label.text.strip() == name:
                label.click()
        wait.until(lambda drv: f"{name}_display" in src())

    d.find_element(By.ID, "kf-next").click()  # keyframe 2: the arm at the object
    wait.until(lambda drv: len(drv.find_elements(By.CSS_SELECTOR, "#kf-views img")) >= 5)
    wait.until(lambda drv: "front_display" in src())
    pick_camera("left_shoulder")  # beside the arm: the gripper and the objects, unoccluded
    time.sleep(1)
    d.find_element(By.ID, "kf-image").screenshot(str(tmp_path / "library_keyframe.png"))
    shot(d, tmp_path, "library_cameras")
    out = os.environ.get("DR_SCREENSHOT_DIR")
    if out:
        shutil.copy(tmp_path / "library_keyframe.png", Path(out) / "library_keyframe.png")
    with Image.open(tmp_path / "library_keyframe.png") as im:
        px = im.convert("RGB")
        assert min(px.size) >= 250  # the display render, not the 128 px feature image
        colours = px.quantize(32).getcolors()
        assert len(colours) >= 8  # table, robot, objects: not a blank or single-colour frame

    pick_camera("overhead")


# -- issue 15: the Library, toast and Evaluation fixes, on the module's one server --------------
def slider_value(d) -> int:
    return int(float(d.find_element(By.CSS_SELECTOR, "#kf-slider input[type=number]").get_attribute("value")))


def toasts(d) -> str:
    return " / ".join(e.text for e in d.find_elements(By.CSS_SELECTOR, ".toast-body"))


def pick(d, wait, dropdown_id: str, choice: str) -> None:
    """Choose ``choice`` in a Gradio dropdown as a user does: open it, click the option."""
    option = f"#{dropdown_id} li[role=option][aria-label='{choice}']"
    d.find_element(By.CSS_SELECTOR, f"#{dropdown_id} input").click()
    wait.until(lambda drv: drv.find_elements(By.CSS_SELECTOR, option))
    d.find_element(By.CSS_SELECTOR, option).click()


def test_keyframe_stepping_stops_at_the_ends(server, browser):
    """keyframe ▶ at the last keyframe stays there (it used to push the slider past its
    maximum, and every panel showed Error); ◀ at keyframe 0 likewise."""
    url, library = server
    d = browser
    wait = WebDriverWait(d, 60)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    from dr_core.data.store import LibraryStore

    with LibraryStore.open(library) as store:
        kmax = len(next(iter(store.demos())).keyframes) - 1
    for _ in range(kmax + 2):
        d.find_element(By.ID, "kf-next").click()
        time.sleep(0.3)
    wait.until(lambda drv: text_of(drv, "#label-verdict") and f"keyframe {kmax} " in drv.page_source)
    time.sleep(1)
    assert slider_value(d) == kmax and not toasts(d)
    assert d.find_element(By.CSS_SELECTOR, "#label-edit textarea").get_attribute("value")  # a label shows
    for _ in range(kmax + 2):
        d.find_element(By.ID, "kf-prev").click()
        time.sleep(0.3)
    wait.until(lambda drv: "o_0 is the start" in text_of(drv, "#label-verdict"))
    assert slider_value(d) == 0 and not toasts(d)


def test_filtering_the_table_opens_a_demo_it_shows(server, browser):
    url, _ = server
    d = browser
    wait = WebDriverWait(d, 60)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    opened = lambda: d.find_element(By.CSS_SELECTOR, "#demo-id input").get_attribute("value")  # noqa: E731
    assert not opened().startswith("open_drawer")
    pick(d, wait, "f-task", "open_drawer")
    wait.until(lambda drv: opened().startswith("open_drawer-"))
    wait.until(lambda drv: opened() in text_of(drv, "#demo-header"))  # the demo itself is open
    assert "close_box" not in text_of(d, "#episodes") and not toasts(d)


def test_library_images_are_whole_frames_that_fill_their_panels(server, browser, tmp_path):
    """The strip and the camera gallery show whole frames (contain, never cover-cropped), one
    column wide each, and the keyframe image fills its panel (a 128 px image is scaled up)."""
    url, _ = server
    d = browser
    wait = WebDriverWait(d, 60)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    d.find_element(By.ID, "kf-next").click()
    wait.until(lambda drv: len(drv.find_elements(By.CSS_SELECTOR, "#kf-views img")) >= 5)
    time.sleep(1)
    m = d.execute_script(
        """
        const box = (e) => { const r = e.getBoundingClientRect(); return [r.width, r.height]; };
        const fit = (s) => [...document.querySelectorAll(s)].map(i => getComputedStyle(i).objectFit);
        const kf = document.querySelector('#kf-image img');
        return {strip: fit('#filmstrip img'), views: fit('#kf-views img'),
                stripImg: box(document.querySelector('#filmstrip img')),
                strip_w: box(document.querySelector('#filmstrip'))[0],
                kf: box(kf), kfPanel: box(kf.parentElement), kfNatural: kf.naturalWidth};
        """
    )
    assert m["strip"] and set(m["strip"]) == {"contain"} and set(m["views"]) == {"contain"}
    assert m["stripImg"][0] <= m["strip_w"] / 8 + 2  # a column of 8, not stretched to the strip
    assert m["kf"][0] >= m["kfNatural"] and m["kf"][1] >= 0.95 * min(m["kfPanel"])  # fills the panel
    d.execute_script(  # a 128 px frame (an imported library's feature image) fills it as well
        "const i = document.querySelector('#kf-image img'); const c = document.createElement('canvas');"
        "c.width = c.height = 128; i.src = c.toDataURL();"
    )
    time.sleep(0.5)
    assert (
        d.execute_script("return document.querySelector('#kf-image img').getBoundingClientRect().height")
        > 200
    )
    shot(d, tmp_path, "library_fixed")


def test_error_toast_shows_angle_brackets(server, browser):
    """The importer's "<task>/... episode folders" reaches the toast as typed (Gradio renders a
    toast as HTML, which swallowed it)."""
    url, library = server
    d = browser
    wait = WebDriverWait(d, 60)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    open_tab(d, "Real robot and import")
    d.find_element(By.CSS_SELECTOR, "#import-src textarea").send_keys(str(library / "no_such_folder"))
    d.find_element(By.CSS_SELECTOR, "#import-out textarea").send_keys(str(library / "imported"))
    d.find_element(By.ID, "import-run").click()
    wait.until(toasts)
    assert "RLBench folder not found" in toasts(d) and "<task>/... episode folders" in toasts(d), toasts(d)


@pytest.mark.slow
def test_evaluation_tab_says_how_to_make_a_run_and_makes_one(server, browser, tmp_path):
    """An empty Evaluation tab shows the `dr eval` command; its button makes that run, which the
    dropdown then offers and shows; picking it from the dropdown (as a user) shows it again."""
    url, _ = server
    d = browser
    wait = WebDriverWait(d, 180)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    open_tab(d, "Evaluation")
    wait.until(lambda drv: "dr eval --predictor recompose" in text_of(drv, "#eval-hint"))
    assert "No evaluation runs" in text_of(d, "#eval-hint")
    d.find_element(By.ID, "eval-quick").click()
    wait.until(lambda drv: "1 run(s)" in text_of(drv, "#eval-hint") or toasts(drv))
    assert not toasts(d), toasts(d)
    wait.until(lambda drv: "recompose/cdl" in text_of(drv, "#eval-table"))
    run = d.find_element(By.CSS_SELECTOR, "#eval-run input").get_attribute("value")
    assert run.endswith("/quick")
    d.refresh()  # a new page lists the run (the choices are read at load, not at server start)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    open_tab(d, "Evaluation")
    wait.until(lambda drv: "1 run(s)" in text_of(drv, "#eval-hint"))
    pick(d, wait, "eval-run", run)
    wait.until(lambda drv: "recompose/cdl" in text_of(drv, "#eval-table"))
    shot(d, tmp_path, "evaluation")
