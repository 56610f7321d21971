"""What the dashboard's headless-Chromium tests share: the browser, ports, and page helpers.

Debian's ``chromium`` and ``chromium-driver`` (``scripts/setup.sh test`` installs them) are
driven through selenium; each test module makes its own browser with :func:`chromium`, and
:func:`reset` returns it to a fresh browser's state before each of the module's tests. A module
gets that browser by importing the ``chrome`` and ``browser`` fixtures from here (or from a module
that imports them).
"""

from __future__ import annotations

import os
import shutil
import socket
import time
import urllib.request
from pathlib import Path

import pytest
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
HAVE_CHROMIUM = Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()
NO_CHROMIUM = "Debian chromium and chromium-driver are not installed (scripts/setup.sh test installs them)"


_SLOW_FRAMES = """
(() => {
  const later = (cb) => setTimeout(() => cb(performance.now()), 250);
  window.requestAnimationFrame = later;
  window.cancelAnimationFrame = (id) => clearTimeout(id);
})();
"""


def chromium(user_data_dir: Path, window: str = "1400,1800") -> webdriver.Chrome:
    """A fresh headless Chromium with its own profile folder (no shared state between tests)."""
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
        f"--window-size={window}",
        f"--user-data-dir={user_data_dir}",
    ]:
        opts.add_argument(a)
    d = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    d.implicitly_wait(0)
    # Software WebGL redraws the 3D view every animation frame, and on a small CPU that starves
    # the page, the server and the sim alike: every frame of every page draws at most 4 times a
    # second (the view still renders for real, only less often).
    d.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": _SLOW_FRAMES})
    return d


def reset(d: webdriver.Chrome) -> None:
    """Back to a fresh browser's state: one window on a blank page, in its top frame, with no
    cookies, site storage or cache."""
    handles = d.window_handles
    for h in handles[1:]:
        d.switch_to.window(h)
        d.close()
    d.switch_to.window(handles[0])
    d.get("about:blank")
    d.execute_cdp_cmd("Storage.clearDataForOrigin", {"origin": "*", "storageTypes": "all"})
    d.execute_cdp_cmd("Network.clearBrowserCookies", {})
    d.execute_cdp_cmd("Network.clearBrowserCache", {})


@pytest.fixture(scope="module")
def chrome(tmp_path_factory):
    """One headless Chromium for a test module; its tests take it as ``browser``."""
    d = chromium(tmp_path_factory.mktemp("chrome"))
    yield d
    d.quit()


@pytest.fixture
def browser(chrome):
    """The module's Chromium as a fresh one is (:func:`reset`): one blank window, no cookies,
    site storage or cache."""
    reset(chrome)
    return chrome


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url: str, timeout: float) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            urllib.request.urlopen(url, timeout=2)
            return
        except OSError:
            time.sleep(0.5)
    raise TimeoutError(f"{url} did not answer within {timeout} s")


def shot(d, tmp_path: Path, name: str) -> None:
    """A screenshot in the test's folder, and in $DR_SCREENSHOT_DIR when set."""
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
