"""Dashboard speed on the shipped library: page ready after start, demo switch, label save.

    python benchmarks/bench_dashboard.py

Targets (issue 5): page ready < 3 s after start, switching demos < 300 ms, a durable label save
< 50 ms. Runs on a private copy of the shipped library.
"""

from __future__ import annotations

import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def page_ready(library: Path) -> tuple[float, float]:
    """(seconds to the first HTTP answer, seconds until the browser shows the first demo)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    port = free_port()
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [
            sys.executable,
            str(ROOT / "app.py"),
            "--library",
            str(library),
            "--port",
            str(port),
            "--viser-port",
            str(free_port()),
            "--encoder",
            "none",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=ROOT,
    )
    try:
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=1)
                break
            except OSError:
                time.sleep(0.05)
        t_http = time.perf_counter() - t0
        opts = webdriver.ChromeOptions()
        for a in [
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            f"--user-data-dir={tempfile.mkdtemp()}",
        ]:
            opts.add_argument(a)
        d = webdriver.Chrome(
            service=Service(shutil.which("chromedriver") or "/usr/bin/chromedriver"), options=opts
        )
        try:
            t1 = time.perf_counter()
            d.get(f"http://127.0.0.1:{port}/")
            WebDriverWait(d, 60).until(
                lambda drv: (
                    "valid" in "".join(e.text for e in drv.find_elements(By.CSS_SELECTOR, "#label-verdict"))
                )
            )
            t_page = time.perf_counter() - t1
        finally:
            d.quit()
        return t_http, t_page
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def handlers(library: Path) -> tuple[list[float], list[float]]:
    from dr_core.run_config import RunConfig
    from dr_core.workbench import labels as wb
    from dr_core.workspace import Workspace
    from ui.context import UIContext
    from ui.tabs import library as tab

    ws = Workspace(library, RunConfig(encoder="none"))
    ctx = UIContext(ws=ws)
    demos = ws.demos()
    switch, save = [], []
    for d in demos[:20]:
        t = time.perf_counter()
        tab.open_all(ctx, tab.Selection(), d.id)  # the demo panels and its first keyframe's
        switch.append(time.perf_counter() - t)
    for d in demos[:20]:
        other = next(o for o in sorted(d.keyframes[0].scene) if o not in d.skills[0].objects)
        v = ws.store.demo_version(d.id)
        t = time.perf_counter()
        wb.save_label(ws, d.id, 0, f"Reach[{other}]", v)
        save.append(time.perf_counter() - t)
    ws.close()
    return switch, save


def main() -> None:
    from dr_core.data.paths import SHIPPED_LIBRARY, copy_library

    tmp = Path(tempfile.mkdtemp())
    lib = copy_library(SHIPPED_LIBRARY, tmp / "library")
    switch, save = handlers(lib)
    print(
        f"switch demo (open + first keyframe, handler): median {statistics.median(switch) * 1e3:.1f} ms, "
        f"max {max(switch) * 1e3:.1f} ms over {len(switch)} demos"
    )
    print(
        f"label save (validate + SQLite commit): median {statistics.median(save) * 1e3:.1f} ms, "
        f"max {max(save) * 1e3:.1f} ms over {len(save)} saves"
    )
    if shutil.which("chromium") or os.path.exists("/usr/bin/chromium"):
        t_http, t_page = page_ready(lib)
        print(
            f"start -> first HTTP answer: {t_http:.2f} s; page load -> first demo shown: {t_page:.2f} s; "
            f"total {t_http + t_page:.2f} s"
        )
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
