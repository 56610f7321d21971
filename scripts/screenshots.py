"""Take the README's screenshots from a real start of the dashboard, one per tab.

    .venv/bin/python scripts/screenshots.py            # writes assets/screenshots/*.png

It starts ``app.py`` as a user does (the default library copy in the user cache, the default
backends), makes a small evaluation run for the Evaluation tab, drives headless Debian
Chromium through each tab doing what a user does there, and saves a PNG per tab.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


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


def browser(user_dir: Path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--window-size=1400,1500",
        "--hide-scrollbars",
        f"--user-data-dir={user_dir}",
    ):
        opts.add_argument(a)
    return webdriver.Chrome(
        service=Service(shutil.which("chromedriver") or "/usr/bin/chromedriver"), options=opts
    )


def text_of(d, css: str) -> str:
    from selenium.webdriver.common.by import By

    els = d.find_elements(By.CSS_SELECTOR, css)
    return els[0].text if els else ""


def value_of(d, css: str) -> str:
    from selenium.webdriver.common.by import By

    els = d.find_elements(By.CSS_SELECTOR, css)
    return (els[0].get_attribute("value") or "") if els else ""


def click(d, elem_id: str) -> None:
    from selenium.webdriver.common.by import By

    el = d.find_element(By.ID, elem_id)
    d.execute_script("arguments[0].scrollIntoView({block: 'center'});", el)
    el.click()


def open_tab(d, name: str) -> None:
    from selenium.webdriver.common.by import By

    for b in d.find_elements(By.CSS_SELECTOR, "button[role=tab]"):
        if b.text.strip() == name:
            b.click()
            time.sleep(1.0)
            return
    raise SystemExit(f"no tab {name!r} in the dashboard")


def shot(d, out: Path, name: str, top_id: str | None = None) -> None:
    from selenium.webdriver.common.by import By

    if top_id:
        d.execute_script("arguments[0].scrollIntoView({block: 'start'});", d.find_element(By.ID, top_id))
    else:
        d.execute_script("window.scrollTo(0, 0);")
    time.sleep(0.5)
    d.save_screenshot(str(out / f"{name}.png"))
    print(f"wrote {out / name}.png")


def main(argv: list[str] | None = None) -> int:
    from selenium.webdriver.support.ui import WebDriverWait

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=ROOT / "assets" / "screenshots")
    p.add_argument("--timeout", type=float, default=300, help="seconds to wait for a slow step")
    p.add_argument(
        "--tabs", default="library,retrieval,rollout,evaluation,robot,settings", help="which to take"
    )
    p.add_argument(
        "--coverage-task",
        help="also take retrieval_coverage.png: the Retrieval tab's coverage view on this task "
        "(e.g. a Level-3 task, whose plan no single seen task's demos hold)",
    )
    args = p.parse_args(argv)
    if args.coverage_task:
        from dr_core.envs import task_info
        from dr_core.envs.exceptions import UnknownTaskError

        try:
            task_info(args.coverage_task)
        except UnknownTaskError as e:  # before the app and the browser start
            p.error(str(e))
    args.out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="dr-shots-"))
    runs = work / "runs"
    env = {**os.environ, "DR_RUNS": str(runs), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env.setdefault("DR_LLM_THREADS", "1")  # a busy 2-core machine: one llama.cpp thread is faster
    dr = [str(Path(sys.executable).parent / "dr")]
    from dr_core.envs import task_names

    task = task_names("unseen")[0]
    subprocess.run(
        [*dr, "eval", "--predictor", "recompose", "--tasks", task, "--episodes", "1", "--seeds", "1",
         "--out", str(runs / "recompose-demo"), "--no-progress"],
        check=True, env=env, cwd=work,
    )  # fmt: skip
    port, vport = free_port(), free_port()
    log = open(work / "app.log", "w")
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "app.py"), "--port", str(port), "--viser-port", str(vport)],
        stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT,
    )  # fmt: skip
    d = None
    try:
        wait_http(f"http://127.0.0.1:{port}/", 180)
        d = browser(work / "chrome")
        slow = WebDriverWait(d, args.timeout)
        d.get(f"http://127.0.0.1:{port}/")
        slow.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
        want = set(args.tabs.split(","))
        if "library" in want:
            click(d, "kf-next")
            time.sleep(2)
            shot(d, args.out, "library")
        if "retrieval" in want:
            retrieval(d, slow, args.out, task)
        if args.coverage_task:
            coverage(d, slow, args.out, args.coverage_task)
        if "rollout" in want:
            rollout(d, slow, args.out)
        if "evaluation" in want:
            try:
                evaluation(d, slow, args.out)
            except Exception as e:  # a missing shot must not cost the others
                print(f"warning: no evaluation screenshot ({type(e).__name__}: {e})", file=sys.stderr)
        if "robot" in want:
            open_tab(d, "Real robot and import")
            click(d, "xarm-connect")
            slow.until(lambda drv: "DRY RUN" in text_of(drv, "#xarm-status"))
            shot(d, args.out, "robot")
        if "settings" in want:
            open_tab(d, "Settings")
            shot(d, args.out, "settings")
    finally:
        if d is not None:
            d.quit()
        proc.terminate()
        proc.wait(timeout=30)
        log.close()
    print(f"app log: {work / 'app.log'}")
    return 0


def retrieval(d, slow, out: Path, task: str) -> None:
    open_tab(d, "Retrieval and prompt")
    click(d, "ret-load")
    slow.until(lambda drv: task in d.page_source and "seed" in d.page_source)
    time.sleep(2)
    click(d, "ret-plan")
    slow.until(lambda drv: value_of(drv, "#ret-plan-text textarea").strip())
    click(d, "ret-rank")
    slow.until(lambda drv: "dynamic" in text_of(drv, "#ret-ranking"))
    click(d, "ret-prompt")
    slow.until(
        lambda drv: (
            "Observation" in text_of(drv, "#ret-prompt-text") or len(text_of(drv, "#ret-prompt-text")) > 200
        )
    )
    click(d, "ret-llm")
    slow.until(lambda drv: value_of(drv, "#ret-reply textarea").strip())
    time.sleep(1)
    shot(d, out, "retrieval", top_id="ret-ranking")


def coverage(d, slow, out: Path, task: str) -> None:
    """Load ``task``'s scene, plan and retrieve; shoot the coverage view (gap, picks, gap after)."""
    from selenium.webdriver.common.by import By

    open_tab(d, "Retrieval and prompt")
    option = f"#ret-task li[role=option][aria-label='{task}']"
    d.find_element(By.CSS_SELECTOR, "#ret-task input").click()
    slow.until(lambda drv: drv.find_elements(By.CSS_SELECTOR, option))
    item = d.find_element(By.CSS_SELECTOR, option)
    d.execute_script("arguments[0].scrollIntoView({block: 'center'});", item)  # a long list
    item.click()
    click(d, "ret-load")
    slow.until(lambda drv: task in text_of(drv, "#ret-title"))
    time.sleep(2)
    click(d, "ret-plan")
    slow.until(lambda drv: value_of(drv, "#ret-plan-text textarea").strip())
    click(d, "ret-rank")
    slow.until(lambda drv: "dynamic" in text_of(drv, "#ret-ranking"))
    slow.until(lambda drv: "gap after the dynamic library" in text_of(drv, "#ret-coverage"))
    time.sleep(1)
    shot(d, out, "retrieval_coverage", top_id="ret-coverage")


def rollout(d, slow, out: Path) -> None:
    open_tab(d, "Rollout")
    click(d, "ro-run")
    slow.until(lambda drv: text_of(drv, "#ro-progress").startswith(("SUCCESS", "FAILED", "STOPPED", "error")))
    time.sleep(2)
    shot(d, out, "rollout")


def evaluation(d, slow, out: Path) -> None:
    """Pick the run in the dropdown as a user does: open it, click the option (Gradio marks
    each with role=option and the choice as aria-label), wait for the table."""
    from selenium.webdriver.common.by import By

    open_tab(d, "Evaluation")
    pick = "#eval-run li[role=option][aria-label$='recompose-demo']"
    slow.until(lambda drv: _open_dropdown(drv, "#eval-run input", pick))
    d.find_element(By.CSS_SELECTOR, pick).click()
    slow.until(lambda drv: value_of(drv, "#eval-run input").endswith("recompose-demo"))
    slow.until(lambda drv: "recompose" in text_of(drv, "#eval-table") or _toasts(drv))
    if _toasts(d):
        raise RuntimeError(f"the Evaluation tab reported: {_toasts(d)}")
    time.sleep(2)
    shot(d, out, "evaluation")


def _open_dropdown(d, input_css: str, option_css: str) -> bool:
    """Click the dropdown open (again, until its options are there: a page still loading the
    run list re-renders it)."""
    from selenium.webdriver.common.by import By

    if d.find_elements(By.CSS_SELECTOR, option_css):
        return True
    d.find_element(By.CSS_SELECTOR, input_css).click()
    time.sleep(0.5)
    return bool(d.find_elements(By.CSS_SELECTOR, option_css))


def _toasts(d) -> str:
    from selenium.webdriver.common.by import By

    return " / ".join(e.text for e in d.find_elements(By.CSS_SELECTOR, ".toast-body"))


if __name__ == "__main__":
    sys.exit(main())
