"""The Library tab follows the store, in headless Chromium: every panel shows what the open demo
and keyframe are now, on a fresh page and after each save, flag, review, undo and redo; the
export keeps the flag note, the review mark and the label source, numbered as the tab numbers
segments; contradictory labels (a skill on an object the gripper does not hold) are warned of.

Each test opens its own demo (the module shares one dashboard and library copy)."""

from __future__ import annotations

import json
import re
import time
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("gradio")
pytest.importorskip("mujoco")
pytest.importorskip("selenium.webdriver")
from selenium.common.exceptions import StaleElementReferenceException  # noqa: E402
from selenium.webdriver.common.by import By  # noqa: E402
from selenium.webdriver.support.ui import WebDriverWait  # noqa: E402

from tests.ui.browser_kit import CHROMEDRIVER, CHROMIUM, shot, text_of  # noqa: E402
from tests.ui.test_browser import browser, chrome, pick, server, toasts  # noqa: E402, F401 - shared fixtures

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()),
        reason="Debian chromium and chromium-driver are not installed (scripts/setup.sh test installs them)",
    ),
]
WAIT = 120  # a busy machine answers slowly; nothing here is timed


def click(d, elem_id: str) -> None:
    el = d.find_element(By.ID, elem_id)
    d.execute_script("arguments[0].scrollIntoView({block: 'center'});", el)
    el.click()


def set_text(d, css: str, text: str) -> None:
    box = d.find_element(By.CSS_SELECTOR, css)
    box.clear()
    box.send_keys(text)


def opened(d) -> str:
    return d.find_element(By.CSS_SELECTOR, "#demo-id input").get_attribute("value")


def open_task(d, wait, task: str) -> str:
    """Filter the table to ``task``, which opens its first demo; returns the demo's id."""
    pick(d, wait, "f-task", task)
    wait.until(lambda drv: opened(drv).startswith(f"{task}-"))
    demo = opened(d)
    wait.until(lambda drv: demo in text_of(drv, "#demo-header") and "valid" in text_of(drv, "#label-verdict"))
    return demo


def shown_keyframe(d, wait) -> int:
    """The keyframe number of the info line, once it shows one (not Gradio's "processing")."""
    return int(wait.until(lambda drv: re.match(r"keyframe (\d+) ", text_of(drv, "#kf-info"))).group(1))


def go_to_keyframe(d, wait, k: int) -> None:
    while (now := shown_keyframe(d, wait)) != k:
        click(d, "kf-next" if now < k else "kf-prev")
        wait.until(lambda drv, now=now: f"keyframe {now} " not in text_of(drv, "#kf-info"))


def table_row(d, demo_id: str) -> list[str]:
    """The episodes table's cells of ``demo_id`` as shown (empty if the row is not shown)."""
    return d.execute_script(
        """
        for (const row of document.querySelectorAll('#episodes .virtual-body [role=row]')) {
          const cells = [...row.querySelectorAll('[role=gridcell]')].map(c => c.textContent.trim());
          if (cells[0] === arguments[0]) return cells;
        }
        return [];
        """,
        demo_id,
    )


def status_and_flag(d, demo_id: str) -> tuple[str, str]:
    row = table_row(d, demo_id)
    return (row[4], row[5]) if len(row) > 5 else ("", "")


def first_demo(library: Path):
    from dr_core.data.store import LibraryStore

    with LibraryStore.open(library) as store:
        return next(iter(store.demos()))


def test_all_cameras_show_on_a_fresh_page(server, browser, tmp_path):  # noqa: F811
    """A new page shows every camera of the first demo's keyframe, before any keyframe is stepped."""
    url, _ = server
    d = browser
    wait = WebDriverWait(d, WAIT)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    wait.until(lambda drv: len(drv.find_elements(By.CSS_SELECTOR, "#kf-views img")) >= 5)
    captions = text_of(d, "#kf-views")
    assert all(cam in captions for cam in ("front", "overhead", "left_shoulder", "right_shoulder", "wrist"))
    d.execute_script("document.getElementById('kf-views').scrollIntoView({block: 'center'});")
    time.sleep(1)
    shot(d, tmp_path, "i23-5-cameras-on-load")


def test_episodes_table_follows_every_save_flag_review_undo_and_redo(server, browser, tmp_path):  # noqa: F811
    url, library = server
    d = browser
    wait = WebDriverWait(d, WAIT)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    demo = first_demo(library)
    assert opened(d) == demo.id
    wait.until(lambda drv: status_and_flag(drv, demo.id) == ("auto", ""))
    other = next(o for o in sorted(demo.keyframes[0].scene) if o not in demo.skills[0].objects)

    set_text(d, "#label-edit textarea", f"Reach[{other}]")
    wait.until(lambda drv: text_of(drv, "#label-verdict").strip() == "valid")
    click(d, "label-save")
    wait.until(lambda drv: "saved segment 1" in text_of(drv, "#label-status"))
    wait.until(lambda drv: status_and_flag(drv, demo.id) == ("edited", ""))  # save

    set_text(d, "#flag-note textarea", "lid closes late")
    d.find_element(By.CSS_SELECTOR, "#flag-box input").click()
    click(d, "flag-set")
    wait.until(lambda drv: status_and_flag(drv, demo.id) == ("edited", "yes"))  # flag
    assert "FLAGGED: lid closes late" in text_of(d, "#demo-header")

    click(d, "label-undo")
    wait.until(lambda drv: status_and_flag(drv, demo.id) == ("auto", "yes"))  # undo
    assert d.find_element(By.CSS_SELECTOR, "#label-edit textarea").get_attribute("value") == str(
        demo.skills[0]
    )
    click(d, "label-redo")
    wait.until(lambda drv: status_and_flag(drv, demo.id) == ("edited", "yes"))  # redo
    click(d, "label-reviewed")
    wait.until(lambda drv: status_and_flag(drv, demo.id) == ("reviewed", "yes"))  # review
    assert "labels reviewed" in text_of(d, "#demo-header") and not toasts(d)
    d.refresh()  # a new page reads the table from the store, not from the server's start
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    wait.until(lambda drv: status_and_flag(drv, demo.id) == ("reviewed", "yes"))
    assert d.find_element(By.CSS_SELECTOR, "#flag-note textarea").get_attribute("value") == "lid closes late"
    d.execute_script("document.getElementById('episodes').scrollIntoView({block: 'start'});")
    time.sleep(1)
    shot(d, tmp_path, "i23-6a-table-after-review")


def test_label_source_follows_the_store_after_an_edit(server, browser, tmp_path):  # noqa: F811
    url, _ = server
    d = browser
    wait = WebDriverWait(d, WAIT)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    open_task(d, wait, "open_drawer")
    wait.until(lambda drv: "label source: ground_truth" in text_of(drv, "#kf-info"))
    text = d.find_element(By.CSS_SELECTOR, "#label-edit textarea").get_attribute("value")
    verb, obj = text.split("[")
    new = f"{'Move' if verb != 'Move' else 'Reach'}[{obj}"
    set_text(d, "#label-edit textarea", new)
    wait.until(lambda drv: "error" not in text_of(drv, "#label-verdict") and text_of(drv, "#label-verdict"))
    click(d, "label-save")
    wait.until(lambda drv: "saved segment 1" in text_of(drv, "#label-status") or toasts(drv))
    assert not toasts(d), toasts(d)
    wait.until(lambda drv: "label source: human" in text_of(drv, "#kf-info"))
    click(d, "label-undo")
    wait.until(lambda drv: "label source: ground_truth" in text_of(drv, "#kf-info"))
    click(d, "label-redo")
    wait.until(lambda drv: "label source: human" in text_of(drv, "#kf-info"))
    shot(d, tmp_path, "i23-6b-source-human")


def test_export_keeps_the_flag_note_review_source_and_the_segment_number_shown(server, browser, tmp_path):  # noqa: F811
    url, _ = server
    d = browser
    wait = WebDriverWait(d, WAIT)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    demo = open_task(d, wait, "stack_blocks")

    set_text(d, "#flag-note textarea", "the stack wobbles")
    d.find_element(By.CSS_SELECTOR, "#flag-box input").click()
    click(d, "flag-set")
    wait.until(lambda drv: "flagged for review" in text_of(drv, "#label-status"))
    click(d, "label-reviewed")
    wait.until(lambda drv: "labels marked as reviewed" in text_of(drv, "#label-status"))
    go_to_keyframe(d, wait, 2)  # Reach[red_block]: the gripper stays open
    new = "Reach[green_block]"
    set_text(d, "#label-edit textarea", new)
    wait.until(lambda drv: "error" not in text_of(drv, "#label-verdict") and text_of(drv, "#label-verdict"))
    click(d, "label-save")
    wait.until(lambda drv: "saved segment" in text_of(drv, "#label-status") or toasts(drv))
    assert not toasts(d), toasts(d)
    shown = int(text_of(d, "#label-status").split("saved segment ")[1].split(":")[0])
    assert shown == 2
    strip = "return document.getElementById('filmstrip').textContent"
    wait.until(lambda drv: f"2: {new}" in drv.execute_script(strip))  # the save's refresh arrived

    def served_link() -> str:
        """The download link's address once the file panel shows one (it re-renders on export)."""
        links = d.find_elements(By.CSS_SELECTOR, "#labels-file a[href]")
        try:
            return links[0].get_attribute("href") if links else ""
        except StaleElementReferenceException:
            return ""

    def export(after: str = "") -> tuple[str, dict]:
        """Click Export and read the file the page then links to (a link other than ``after``)."""
        click(d, "labels-export")
        href = wait.until(lambda drv: (link := served_link()) and link != after and link)
        with urllib.request.urlopen(href, timeout=60) as r:  # the file the page serves
            return href, json.loads(r.read())

    first, data = export()
    entry = data["demos"][demo]
    seg = next(lab for lab in entry["labels"] if lab["segment"] == shown)
    assert (seg["text"], seg["source"]) == (new, "human")
    assert entry["flagged"] is True and entry["flag_note"] == "the stack wobbles"
    kinds = [h["kind"] for h in entry["history"]]
    assert kinds[-2:] == ["review", "set"] and entry["reviewed"] is False  # edited after the review
    assert entry["history"][-1]["segment"] == shown and entry["history"][-1]["new"] == new

    click(d, "label-reviewed")  # checked again after the edit
    wait.until(lambda drv: "labels reviewed" in text_of(drv, "#demo-header"))
    href, data = export(after=first)  # the new file's content is another, so is its link
    entry = data["demos"][demo]
    assert entry["reviewed"] is True and entry["flag_note"] == "the stack wobbles"
    d.execute_script("document.getElementById('labels-export').scrollIntoView({block: 'center'});")
    time.sleep(1)
    shot(d, tmp_path, "i23-7-export")
    # What the served file says about the demo, laid over the page for the screenshot.
    shown_entry = {**entry, "history": entry["history"][-3:]}
    d.execute_script(
        """
        const pre = document.createElement('pre');
        pre.textContent = arguments[0];
        Object.assign(pre.style, {position: 'fixed', inset: '0', margin: '0', padding: '16px',
                                  background: '#fff', overflow: 'auto', zIndex: 10000, fontSize: '13px'});
        document.body.appendChild(pre);
        """,
        f"labels.json as served at {href}\n(demo {demo}; the last 3 history entries)\n\n"
        + json.dumps(shown_entry, indent=2),
    )
    time.sleep(1)
    shot(d, tmp_path, "i23-7-export-json")


def test_a_skill_on_an_object_the_gripper_does_not_hold_is_warned_of(server, browser, tmp_path):  # noqa: F811
    url, _ = server
    d = browser
    wait = WebDriverWait(d, WAIT)
    d.get(url)
    wait.until(lambda drv: "valid" in text_of(drv, "#label-verdict"))
    open_task(d, wait, "pick_and_lift")  # Reach, Reach, Grasp[red_block], Lift[red_block]
    go_to_keyframe(d, wait, 4)
    assert d.find_element(By.CSS_SELECTOR, "#label-edit textarea").get_attribute("value") == "Lift[red_block]"
    set_text(d, "#label-edit textarea", "Lift[green_block]")
    wait.until(lambda drv: "green_block" in text_of(drv, "#label-verdict"))
    verdict = text_of(d, "#label-verdict")
    assert "Lift[green_block] acts on green_block but the gripper holds red_block (grasped at segment 3)" in (
        verdict
    ), verdict
    assert verdict.strip() != "valid"
    d.execute_script("document.getElementById('label-edit').scrollIntoView({block: 'center'});")
    time.sleep(1)
    shot(d, tmp_path, "i23-9-held-object-warning")
