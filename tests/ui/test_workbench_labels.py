"""The Library tab's logic on a real store (a copy of the shipped library)."""

from __future__ import annotations

import json
import re

import pytest

from dr_core.data.store import LabelConflictError, LibraryStore
from dr_core.exceptions import DRError, SkillLabelError
from dr_core.workbench import labels as wb
from dr_core.workbench import positions as wb_positions


def first_demo(ws, task=None):
    return next(d for d in ws.demos() if task is None or d.task == task)


def other_object(demo):
    """A scene object that segment 1's label does not name, for an edit that changes it."""
    return next(o for o in sorted(demo.keyframes[0].scene) if o not in demo.skills[0].objects)


def test_episode_list_and_filters(ws):
    rows = wb.episode_rows(ws)
    assert len(rows) == len(ws.demos()) and rows[0][:2] == [ws.demos()[0].id, ws.demos()[0].task]
    task = ws.demos()[0].task
    assert {r[1] for r in wb.episode_rows(ws, wb.EpisodeFilter(task=task))} == {task}
    verb = ws.demos()[0].skills[0].verb
    assert all(verb in r[6] for r in wb.episode_rows(ws, wb.EpisodeFilter(skill=verb)))
    assert all(r[4] == "auto" for r in wb.episode_rows(ws, wb.EpisodeFilter(status="auto")))
    assert wb.episode_rows(ws, wb.EpisodeFilter(flagged=True)) == []
    with pytest.raises(Exception, match="valid: unlabelled, proposed, auto, reviewed, edited"):
        wb.EpisodeFilter(status="great")


def test_demo_view_has_images_labels_and_actions(ws):
    d = first_demo(ws)
    view = wb.demo_view(ws, d.id)
    assert len(view.frames) == d.num_segments + 1
    assert view.frames[0].label == "" and view.frames[1].label == str(d.skills[0])
    assert all(f.image and f.image.endswith((".png", ".webp", ".jpg")) for f in view.frames)
    assert json.loads(view.frames[1].action) == list(d.keyframes[1].action.discrete)


def test_demo_view_shows_every_camera_with_display_renders_first(ws):
    from pathlib import Path

    from ui.tabs import library as tab

    demo_id = ws.demos()[0].id
    f = wb.demo_view(ws, demo_id).frames[1]
    cams = [c for c, _ in f.views]
    assert cams[:5] == list(wb.CAMERA_ORDER)  # the shipped library stores RLBench's five cameras
    assert all(Path(p).is_file() for _, p in f.views)
    assert f.image == dict(f.views)["front"] and f.image.endswith("_display.webp")
    image, gallery = tab.camera_views(
        type("Ctx", (), {"ws": ws})(), tab.Selection(demo_id=demo_id), 1, "wrist"
    )
    assert image == dict(f.views)["wrist"] and [c for _, c in gallery] == cams
    # A library without display renders shows the feature images.
    assert wb.camera_views({"front": Path("/x/kf000_front.webp")}) == (("front", "/x/kf000_front.webp"),)


def test_live_validation_names_the_problem(ws):
    d = first_demo(ws)
    assert wb.check_label(ws, d.id, 0, str(d.skills[0])).ok
    bad = wb.check_label(ws, d.id, 0, "Fly[x]")
    assert not bad.ok and "unknown verb 'Fly'" in bad.message and "Valid verbs" in bad.message
    unknown_obj = wb.check_label(ws, d.id, 0, "Reach[unicorn]")
    assert not unknown_obj.ok and "not in the scene" in unknown_obj.message
    assert "does not exist" in wb.check_label(ws, d.id, 99, "Reach[x]").message


def test_gripper_constraint_is_checked_live(ws):
    d = next(d for d in ws.demos() if any(s.verb == "Grasp" for s in d.skills))
    k = next(i for i, s in enumerate(d.skills) if s.verb == "Grasp")
    obj = d.skills[k].objects[0]
    check = wb.check_label(ws, d.id, k, f"Reach[{obj}]")
    assert not check.ok and "gripper closes here, so the label must be Grasp" in check.message


def test_save_is_durable_versioned_and_refuses_stale_writes(ws, library_dir):
    d = first_demo(ws)
    v0 = ws.store.demo_version(d.id)
    target = other_object(d)
    v1 = wb.save_label(ws, d.id, 0, f"Reach[{target}]", v0)
    assert v1 == v0 + 1
    with LibraryStore.open(library_dir) as other:  # a second process sees it
        assert str(other.get_demo(d.id).skills[0]) == f"Reach[{target}]"
        assert other.get_demo(d.id).skills[0].source == "human"
    assert wb.label_status(next(x for x in ws.demos() if x.id == d.id)) == "edited"
    # A second editor still holding v0 is refused, and nothing is lost.
    with pytest.raises(LabelConflictError):
        wb.save_label(ws, d.id, 0, str(d.skills[0]), v0)
    assert str(ws.store.get_demo(d.id).skills[0]) == f"Reach[{target}]"
    with pytest.raises(SkillLabelError):
        wb.save_label(ws, d.id, 0, "Fly[x]", v1)
    assert ws.store.demo_version(d.id) == v1
    rows = wb.history_rows(ws, d.id)
    assert rows[0][2:4] == [str(d.skills[0]), f"Reach[{target}]"]


def test_undo_and_redo(ws):
    d = first_demo(ws)
    original = str(d.skills[0])
    target = other_object(d)
    v = wb.save_label(ws, d.id, 0, f"Reach[{target}]", ws.store.demo_version(d.id))
    assert "undid segment 1" in wb.undo(ws, d.id, v)
    assert str(ws.store.get_demo(d.id).skills[0]) == original
    assert "redid segment 1" in wb.redo(ws, d.id, ws.store.demo_version(d.id))
    assert str(ws.store.get_demo(d.id).skills[0]) == f"Reach[{target}]"


def test_an_edit_invalidates_label_dependent_caches(ws):
    d = first_demo(ws)
    gen = ws.generation
    before = ws.demos()
    target = other_object(d)
    wb.save_label(ws, d.id, 0, f"Reach[{target}]", ws.store.demo_version(d.id))
    assert ws.generation == gen + 1 and ws.demos() is not before


def test_review_mark(ws):
    d = first_demo(ws)
    wb.mark_reviewed(ws, d.id, ws.store.demo_version(d.id))
    assert [r[0] for r in wb.episode_rows(ws, wb.EpisodeFilter(status="reviewed"))] == [d.id]
    wb.save_label(ws, d.id, 0, f"Reach[{other_object(d)}]", ws.store.demo_version(d.id))
    assert [r[4] for r in wb.episode_rows(ws) if r[0] == d.id] == ["edited"]  # changed since the review


def test_undo_redo_stack_order_and_clearing(ws):
    d = first_demo(ws)
    orig, other = str(d.skills[0]), f"Reach[{other_object(d)}]"

    def seg0():
        return str(ws.store.get_demo(d.id).skills[0])

    def version():
        return ws.store.demo_version(d.id)

    wb.save_label(ws, d.id, 0, other, version())  # S1
    wb.save_label(ws, d.id, 0, orig, version())  # S2
    wb.undo(ws, d.id, version())
    assert seg0() == other
    wb.undo(ws, d.id, version())
    assert seg0() == orig
    wb.redo(ws, d.id, version())  # the change undone last (S1) comes back first
    assert seg0() == other
    wb.redo(ws, d.id, version())
    assert seg0() == orig
    assert wb.redo(ws, d.id, version()) == "nothing to redo"
    wb.undo(ws, d.id, version())
    wb.save_label(ws, d.id, 0, orig, version())  # a new edit clears the redo stack
    assert wb.redo(ws, d.id, version()) == "nothing to redo"


def test_flag_export_and_charts(ws, tmp_path):
    d = first_demo(ws)
    wb.set_flag(ws, d.id, True, "check the grasp", ws.store.demo_version(d.id))
    assert [r[0] for r in wb.episode_rows(ws, wb.EpisodeFilter(flagged=True))] == [d.id]
    path = wb.export_labels(ws, tmp_path / "labels.json")
    data = json.loads(path.read_text())
    assert d.id in json.dumps(data)
    freq = dict(wb.skill_frequency(ws.demos()))
    assert freq and all(n > 0 for n in freq.values())
    cov = wb.coverage_per_task(ws.demos())
    assert all(0.0 <= f <= 1.0 for _, f, _ in cov)
    assert wb.skill_frequency_figure(ws.demos()).data and wb.coverage_figure(ws.demos()).data


def test_a_skill_on_an_object_not_held_is_warned_of_on_its_segment_and_from_the_grasp(ws):
    d = first_demo(ws, "pick_and_lift")
    assert [str(s) for s in d.skills][2:] == ["Grasp[red_block]", "Lift[red_block]"]
    check = wb.check_label(ws, d.id, 3, "Lift[green_block]")
    assert check.ok and check.message == (
        "warning: Lift[green_block] acts on green_block but the gripper holds red_block "
        "(grasped at segment 3)"
    )
    # Changing the grasp makes the stored Lift contradictory: the edit's check says so.
    check = wb.check_label(ws, d.id, 2, "Grasp[green_block]")
    assert check.warnings == (
        "segment 4: Lift[red_block] acts on red_block but the gripper holds green_block "
        "(grasped at segment 3)",
    )


def test_the_shipped_labels_have_no_held_object_warnings(ws):
    from dr_core.decompose.skills import validate_demo

    found = [
        f"{d.id}: {w}"
        for d in ws.demos()
        for w in validate_demo(d, ws.movable_objects(d.task), vocabulary=ws.store.vocabulary).warnings
        if "the gripper holds" in w.message
    ]
    assert found == []


def test_the_tab_state_model_fills_every_panel_and_follows_each_write(ws, tmp_path):
    from ui.context import UIContext
    from ui.tabs import library as tab

    ctx = UIContext(ws=ws, export_dir=tmp_path)
    d = first_demo(ws)
    filters = (tab.ANY, tab.ANY, tab.ANY, tab.ANY, False)
    sel = tab.Selection()
    strip, header, _, flagged, note, positions, image, views, label, info, verdict = tab.open_all(
        ctx, sel, d.id
    )
    assert (sel.demo_id, sel.k) == (d.id, 1) and [c for _, c in views] == list(wb.CAMERA_ORDER)
    assert image == {c: p for p, c in views}["front"]  # the gallery is filled when a demo opens
    assert label == str(d.skills[0]) and "label source: ground_truth" in info and verdict == "valid"
    assert (flagged, note) == (False, "") and "labels auto" in header and len(strip) == d.num_segments + 1
    assert positions.splitlines() == [
        f"{n}: {', '.join(f'{v:.4f}' for v in s.position)}" for n, s in sorted(d.keyframes[0].scene.items())
    ]

    def row(out):
        return next(r for r in out[11] if r[0] == d.id)[4:6]

    assert tab.save(ctx, sel, f"Reach[{other_object(d)}]").startswith("saved segment 1")
    out = tab.after_write(ctx, sel, "front", *filters)
    assert "label source: human" in out[9] and "labels edited" in out[1] and row(out) == ["edited", ""]
    tab.flag(ctx, sel, True, "slips")
    out = tab.after_write(ctx, sel, "front", *filters)
    assert out[3:5] == (True, "slips") and "FLAGGED: slips" in out[1] and row(out) == ["edited", "yes"]
    tab.undo(ctx, sel)
    out = tab.after_write(ctx, sel, "front", *filters)
    assert (
        out[8] == str(d.skills[0]) and "label source: ground_truth" in out[9] and row(out) == ["auto", "yes"]
    )
    tab.reviewed(ctx, sel)
    assert row(tab.after_write(ctx, sel, "front", *filters)) == ["reviewed", "yes"]
    assert sel.version == ws.store.demo_version(d.id)


def test_a_refresh_that_a_newer_one_overtook_leaves_the_panels_to_it(ws, tmp_path, monkeypatch):
    gr = pytest.importorskip("gradio")
    from ui.context import UIContext
    from ui.tabs import library as tab

    ctx = UIContext(ws=ws, export_dir=tmp_path)
    d, other = ws.demos()[0], ws.demos()[1]
    sel = tab.Selection()
    tab.open_all(ctx, sel, d.id)
    tab.reviewed(ctx, sel)
    filters = (tab.ANY, tab.ANY, tab.ANY, tab.ANY, False)
    episodes = tab.episodes

    def meanwhile(action):
        def rows(*a):
            action()  # what the session did while this refresh was reading the store
            return episodes(*a)

        monkeypatch.setattr(tab, "episodes", rows)
        out = tab.after_write(ctx, sel, "front", *filters)
        monkeypatch.setattr(tab, "episodes", episodes)
        return ["skip" if isinstance(x, dict) and x == gr.skip() else x for x in out]

    out = meanwhile(lambda: tab.flag(ctx, sel, True, "newer"))  # a newer write: its refresh shows all
    assert out == ["skip"] * 14
    out = meanwhile(lambda: tab.open_all(ctx, sel, other.id))  # another demo: its panels stay
    assert out[:11] == ["skip"] * 11 and out[11] and out[12] is not None
    tab.open_all(ctx, sel, d.id)
    out = meanwhile(lambda: tab.keyframe_panels(ctx, sel, 2))  # another keyframe: its panels stay
    assert "FLAGGED: newer" in out[1] and out[2] == "skip" and out[6:11] == ["skip"] * 5


def test_object_positions_at_o0_are_set_by_hand_checked_and_shown(ws, tmp_path):
    from ui.context import UIContext
    from ui.tabs import library as tab

    ctx = UIContext(ws=ws, export_dir=tmp_path)
    d = first_demo(ws)
    name = sorted(d.keyframes[0].scene)[0]
    sel = tab.Selection()
    tab.open_all(ctx, sel, d.id)
    before = sel.version
    msg = tab.save_positions(ctx, sel, f"{name}: 0.5, -0.1, 0.8")
    assert msg == f"object positions at o_0: set {name} (version {before + 1})" and sel.version == before + 1
    demo = ws.store.get_demo(d.id)
    assert demo.keyframes[0].scene[name].position == (0.5, -0.1, 0.8)
    assert demo.keyframes[0].scene[name].quat_wxyz == d.keyframes[0].scene[name].quat_wxyz  # kept
    assert set(demo.keyframes[0].scene) == set(d.keyframes[0].scene)  # the others are kept too
    out = tab.after_write(ctx, sel, "front", tab.ANY, tab.ANY, tab.ANY, tab.ANY, False)
    assert f"{name}: 0.5000, -0.1000, 0.8000" in out[5]
    objects = ", ".join(sorted(ws.store.metadata.tasks[d.task].objects))
    for text, words in [
        ("teapot: 1, 2, 3", f"'teapot' is not an object of this task; objects: {objects}"),
        (f"{name}: 1, 2", f"{name} needs three finite numbers x, y, z"),
        (f"{name}: near the plate", "is not x, y, z in metres"),
        (f"{name} 1 2 3", "one object per line as name: x, y, z"),
        (f"{name}:", "no position given"),
    ]:
        with pytest.raises(DRError, match=re.escape(words)):
            tab.save_positions(ctx, sel, text)
    assert ws.store.demo_version(d.id) == sel.version  # nothing was written
    with pytest.raises(LabelConflictError):
        wb_positions.save_positions(ws, d.id, f"{name}: 0, 0, 0", sel.version - 1)
