"""One real-browser pass over the dashboard in headless Debian Chromium.

Opens the page, edits a label, saves, reloads and sees it persisted, runs a short rollout and
checks the embedded viser view connected. Screenshots of each tab land in the test's tmp dir
(and in ``$DR_SCREENSHOT_DIR`` when set).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
webdriver = pytest.importorskip("selenium.webdriver")
from selenium.webdriver.chrome.service import Service  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support import expected_conditions as EC  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.skipif(
    not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
    reason="Debian chromium and chromium-driver are not installed (bash scripts/setup.sh test installs them)",
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout: float) -> None:
    import urllib.request

    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            urllib.request.urlopen(url, timeout=2)
            return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"{url} did not answer within {timeout} s")


@pytest.fixture
def server(library_dir, tmp_path):
    port, vport = free_port(), free_port()
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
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


@pytest.fixture
def browser(tmp_path):
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in [
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--window-size=1400,1800",
        f"--user-data-dir={tmp_path / 'chrome'}",
    ]:
        opts.add_argument(a)
    d = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    d.implicitly_wait(0)
    yield d
    d.quit()


def shot(d, tmp_path: Path, name: str) -> None:
    d.save_screenshot(str(tmp_path / f"{name}.png"))
    out = os.environ.get("DR_SCREENSHOT_DIR")
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        d.save_screenshot(str(Path(out) / f"{name}.png"))


def text_of(d, css: str) -> str:
    els = d.find_elements(By.CSS_SELECTOR, css)
    return els[0].text if els else ""


def open_tab(d, name: str) -> None:
    for b in d.find_elements(By.CSS_SELECTOR, "button[role=tab]"):
        if b.text.strip() == name:
            b.click()
            return
    raise AssertionError(f"no tab {name!r}")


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
