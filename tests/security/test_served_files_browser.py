"""In headless Chromium, on the real dashboard (app.py): the library tab's images all load
through the checked file route, and a keyframe image that is a hard link to library.db is left
out of the page and refused on request, without the dashboard opening it (its SQLite lock on
the database holds).

Screenshot: i23-r1-hard-link-left-out.png (in ``$DR_SCREENSHOT_DIR`` when set)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
pytest.importorskip("selenium.webdriver")
from selenium.common.exceptions import TimeoutException  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from tests.security.test_served_files import fetch, lock_held  # noqa: E402
from tests.ui.browser_kit import CHROMEDRIVER, CHROMIUM, shot  # noqa: E402
from tests.ui.test_browser import browser, chrome, server  # noqa: E402, F401, F811 - the same fixtures

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
        reason="Debian chromium and chromium-driver are not installed (scripts/setup.sh test installs them)",
    ),
]

# Every keyframe image on the library tab, and whether the browser could decode it.
IMAGES_JS = """
return [...document.querySelectorAll('#filmstrip img, #kf-image img, #kf-views img')].map(
    i => [i.complete && i.naturalWidth > 0, i.getAttribute('src') || '']);
"""


def page_images(d) -> list[list]:
    return d.execute_script(IMAGES_JS)


def test_a_hard_link_to_the_database_is_left_out_and_every_other_image_loads(server, browser, tmp_path):  # noqa: F811
    from dr_core.data.store import LibraryStore

    url, library = server
    d = browser
    wait = WebDriverWait(d, 180)
    d.get(url)
    wait.until(lambda drv: drv.find_element(By.CSS_SELECTOR, "#demo-id input").get_attribute("value"))
    demo_id = d.find_element(By.CSS_SELECTOR, "#demo-id input").get_attribute("value")
    with LibraryStore.open(library) as store:
        images = store.get_demo(demo_id).keyframes[0].images
    cam = "front_display" if "front_display" in images else "front"  # what the filmstrip shows
    image = Path(images[cam])
    image.unlink()
    os.link(library / "library.db", image)  # the first filmstrip image is now library.db

    d.refresh()
    try:
        wait.until(lambda drv: len(page_images(drv)) >= 2 and all(ok for ok, _ in page_images(drv)))
    except TimeoutException:
        pass  # the assertion below names the broken images
    shown = page_images(d)
    status, _, body = fetch(int(url.rstrip("/").rsplit(":", 1)[1]), str(image))
    shot(d, tmp_path, "i23-r1-hard-link-left-out")
    assert len(shown) >= 2 and all(ok for ok, _ in shown), f"broken: {[u for ok, u in shown if not ok]}"
    assert (status, body[:9]) == (404, b"Not found")
    with LibraryStore.open(library) as store:  # the store no longer hands the link out
        assert cam not in store.get_demo(demo_id).keyframes[0].images
    assert lock_held(library / "library.db"), "the dashboard opened library.db and dropped its lock"
