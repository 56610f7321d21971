"""The label export is lossless, and importing it into a copy of the library reproduces it."""

from __future__ import annotations

import json
import re

import pytest

from dr_core.data.store import LabelConflictError, LibraryStore
from dr_core.data.store.export import EXPORT_VERSION
from dr_core.exceptions import LibraryError
from tests.data.test_store import _demo, _meta


def _library(path, ids=("pick-0000", "pick-0001")):
    store = LibraryStore.create(path, _meta())
    for i in ids:
        store.add_demo(_demo(i, labels=True))
    return store


def _edit(store):
    """Every kind of change the dashboard makes, on pick-0000 and pick-0001."""
    v = store.demo_version
    store.set_label("pick-0000", 2, "Reach[bin]", source="human", expected_version=v("pick-0000"))
    store.set_label("pick-0000", 0, "Reach[bin]", source="human", expected_version=v("pick-0000"))
    store.undo_last("pick-0000", expected_version=v("pick-0000"))
    store.set_label("pick-0000", 1, "Lift[red_block]", source="annotator", expected_version=v("pick-0000"))
    store.undo_last("pick-0000", expected_version=v("pick-0000"))
    store.redo_last("pick-0000", expected_version=v("pick-0000"))
    store.set_flag("pick-0000", True, "the gripper slips at segment 3", expected_version=v("pick-0000"))
    store.mark_reviewed("pick-0000", expected_version=v("pick-0000"))
    store.set_flag("pick-0001", True, "", expected_version=v("pick-0001"))


def _state(store):
    """Everything the store holds about labels. History row ids differ between libraries, so
    an undo or redo note names the change it reverts by the demo's count of changes before it."""
    entries = sorted(store.label_history(), key=lambda e: e.id)
    position = {e.id: sum(x.demo_id == e.demo_id for x in entries if x.id < e.id) for e in entries}
    history = []
    for e in entries:
        row = {k: v for k, v in e.to_dict().items() if k != "id"}
        m = re.match(r"(undo|redo) of change (\d+)$", e.note)
        if m:
            row["note"] = f"{m.group(1)} of the demo's change #{position[int(m.group(2))]}"
        history.append(row)
    return {
        "labels": {
            d.id: [(str(s), s.source, s.labeled_at) if s else None for s in d.skills] for d in store.demos()
        },
        "flags": {s.id: (s.flagged, s.flag_note, s.version) for s in store.list_demos()},
        "reviewed": store.reviewed_ids(),
        "history": sorted(history, key=lambda e: e["demo_id"]),  # each demo's oldest first
    }


def test_export_keeps_flag_notes_review_sources_and_history_numbered_as_the_ui(tmp_path):
    with _library(tmp_path / "a") as store:
        _edit(store)
        out = store.export_labels(tmp_path / "labels.json")
    assert json.loads((tmp_path / "labels.json").read_text()) == out
    assert out["export_version"] == EXPORT_VERSION and "numbered from 1" in out["segment_numbering"]
    d = out["demos"]["pick-0000"]
    assert d["flagged"] is True and d["flag_note"] == "the gripper slips at segment 3"
    assert d["reviewed"] is True and out["demos"]["pick-0001"]["reviewed"] is False
    # The UI's "saved segment 3" (0-based segment 2 in the store) is segment 3 here.
    assert d["labels"][2] == {
        "segment": 3,
        "text": "Reach[bin]",
        "source": "human",
        "labeled_at": d["labels"][2]["labeled_at"],
    }
    assert [lab["segment"] for lab in d["labels"]] == [1, 2, 3]
    assert [lab["source"] for lab in d["labels"]] == ["ground_truth", "annotator", "human"]
    kinds = [(h["change"], h["kind"], h["segment"]) for h in d["history"]]
    assert kinds == [
        (1, "set", 1),
        (2, "set", 2),
        (3, "set", 3),  # the three labels stored with the demo
        (4, "set", 3),
        (5, "set", 1),
        (6, "undo", 1),
        (7, "set", 2),
        (8, "undo", 2),
        (9, "redo", 2),
        (10, "review", None),
    ]
    # An undo or redo names the change it reverts by its number in this list.
    assert [h["note"] for h in d["history"][5:9]] == [
        "undo of change 5",
        "",
        "undo of change 7",
        "redo of change 7",
    ]


def test_round_trip_into_a_fresh_copy_is_exact(tmp_path):
    with _library(tmp_path / "a") as store:
        _edit(store)
        before = store.export_labels()
        state = _state(store)
    with _library(tmp_path / "b") as fresh:  # the same demos, as first stored
        result = fresh.import_labels(before)
        assert result.changed == ("pick-0000", "pick-0001") and result.unchanged == ()
        after = fresh.export_labels()
        assert after == before  # field by field: labels, sources, times, flags, notes, review, history
        got = _state(fresh)
        for key in state:
            assert got[key] == state[key], key
        # Undo and redo still work after the import: they follow the renumbered history.
        v = fresh.demo_version("pick-0000")
        entry = fresh.undo_last("pick-0000", expected_version=v)
        assert (entry.segment, entry.new) == (1, "Lift[red_block]")
        assert fresh.get_demo("pick-0000").skills[1].source == "ground_truth"
        fresh.redo_last("pick-0000", expected_version=fresh.demo_version("pick-0000"))
        assert fresh.get_demo("pick-0000").skills[1].source == "annotator"


def test_import_from_a_file_changes_only_what_differs_and_bumps_versions(tmp_path, monkeypatch):
    from dr_core.data.store import export

    monkeypatch.setattr(export, "_CHUNK", 1)  # read the demos a few ids per query, as a big library does
    with _library(tmp_path / "a") as store:
        _edit(store)
        store.export_labels(tmp_path / "labels.json")
    with _library(tmp_path / "b", ids=("pick-0000", "pick-0001", "pick-0002")) as fresh:
        v2 = fresh.demo_version("pick-0002")
        stale = fresh.demo_version("pick-0000")
        fresh.set_label("pick-0000", 0, "Reach[bin]", source="human", expected_version=stale)
        result = fresh.import_labels(tmp_path / "labels.json")
        assert "imported labels of 2 demo(s)" in str(result)
        assert fresh.demo_version("pick-0002") == v2  # not in the export: untouched
        assert fresh.demo_version("pick-0000") >= stale + 2  # past any version read before
        with pytest.raises(LabelConflictError):
            fresh.set_label("pick-0000", 0, "Reach[red_block]", source="human", expected_version=stale + 1)
        again = fresh.import_labels(tmp_path / "labels.json")
        assert again.changed == () and set(again.unchanged) == {"pick-0000", "pick-0001"}


@pytest.mark.parametrize(
    "mangle, message",
    [
        (lambda d: d.update(format="x"), 'is not a label export (expected "format": "dr-library-labels")'),
        (lambda d: d.pop("export_version"), "export_version None; this dr_core imports version 2"),
        (lambda d: d["demos"].update({"pick-0009": d["demos"]["pick-0000"]}), "not in the library"),
        (lambda d: d["demos"]["pick-0000"].update(task="press"), "has task 'press' in the export"),
        (lambda d: d["demos"]["pick-0000"]["labels"][0].update(text="Fly[x]"), "segment 1: unknown verb"),
        (lambda d: d["demos"]["pick-0000"]["labels"][0].update(segment=0), "must list segments 1..3"),
        (lambda d: d["demos"]["pick-0000"].pop("flag_note"), "lacks flag_note"),
        (lambda d: d["demos"]["pick-0000"].update(reviewed=False), "history ends with a review mark"),
        (
            lambda d: d["demos"]["pick-0000"]["history"][5].update(note="undo of change 9"),
            "an earlier change",
        ),
        (lambda d: d["demos"]["pick-0000"]["history"][0].update(kind="edit"), "kind must be one of"),
    ],
)
def test_a_bad_export_is_refused_naming_the_field_and_nothing_is_written(tmp_path, mangle, message):
    with _library(tmp_path / "a") as store:
        _edit(store)
        data = store.export_labels()
    mangle(data)
    with _library(tmp_path / "b") as fresh:
        before = fresh.export_labels()
        with pytest.raises(LibraryError, match=re.escape(message)):
            fresh.import_labels(data)
        assert fresh.export_labels() == before


def test_cli_exports_and_imports(tmp_path, capsys):
    from dr_core.cli import main

    with _library(tmp_path / "a") as store:
        _edit(store)
    with _library(tmp_path / "b"):
        pass
    assert main(["labels", "export", "--library", str(tmp_path / "a"), str(tmp_path / "l.json")]) == 0
    assert main(["labels", "import", "--library", str(tmp_path / "b"), str(tmp_path / "l.json")]) == 0
    assert "imported labels of 2 demo(s)" in capsys.readouterr().out
    with LibraryStore.open(tmp_path / "a") as a, LibraryStore.open(tmp_path / "b") as b:
        assert a.export_labels() == b.export_labels()
    assert main(["labels", "import", "--library", str(tmp_path / "b"), str(tmp_path / "none.json")]) == 2
    assert "label export not found" in capsys.readouterr().err
