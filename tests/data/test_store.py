"""The library store: real SQLite in WAL mode, images beside it, history, conflicts, errors."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from dr_core.data.records import Demo, Keyframe, ObjectState, Pose
from dr_core.data.store import (
    SCHEMA_VERSION,
    DemoNotFoundError,
    LabelConflictError,
    LibraryCorruptError,
    LibraryMetadata,
    LibraryNotFoundError,
    LibraryStore,
    LibraryVersionError,
    NotALibraryError,
    TaskMeta,
    load_library,
)
from dr_core.decompose.skills import SkillLabel
from dr_core.exceptions import LibraryError, SkillLabelError

BOUNDS = ((0.0, -0.5, 0.0), (1.0, 0.5, 1.0))


def _meta(**kw) -> LibraryMetadata:
    tasks = {
        "pick": TaskMeta(name="pick", objects=("red_block", "bin"), movable_objects=("red_block",)),
        "press": TaskMeta(name="press", objects=("red_button",), movable_objects=(), split="unseen", level=1),
    }
    return LibraryMetadata(suite="test_suite", bounds_min=BOUNDS[0], bounds_max=BOUNDS[1], tasks=tasks, **kw)


def _demo(
    demo_id: str = "pick-0000", task: str = "pick", k: int = 3, labels: bool = False, image: bool = True
) -> Demo:
    codec = _meta().codec()
    rng = np.random.default_rng(len(demo_id))
    kfs = []
    for i in range(k + 1):
        pos = (0.4 + 0.01 * i, 0.0, 0.3 - 0.05 * i)
        kfs.append(
            Keyframe(
                frame=10 * i,
                gripper_pose=Pose(position=pos, quat_wxyz=(0, 1, 0, 0)),
                gripper_open=i < 2,
                joint_positions=(0.1 * i,) * 7,
                scene={
                    "red_block": ObjectState(position=(0.5, 0.0, 0.02), quat_wxyz=(1, 0, 0, 0)),
                    "bin": ObjectState(position=(0.4, 0.2, 0.0)),
                },
                images={"front": rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)} if image else {},
                action=codec.encode_action(pos, (0, 1, 0, 0), i < 2) if i else None,
                label=SkillLabel.parse(
                    ["Reach[red_block]", "Grasp[red_block]", "Lift[red_block]"][i - 1],
                    source="ground_truth",
                    labeled_at=1.0,
                )
                if labels and i
                else None,
            )
        )
    return Demo(id=demo_id, task=task, variation=0, instruction="pick up the red block", keyframes=tuple(kfs))


@pytest.fixture
def store(tmp_path):
    s = LibraryStore.create(tmp_path / "lib", _meta())
    yield s
    s.close()


def test_roundtrip_survives_reopen_with_images_beside_the_db(tmp_path):
    root = tmp_path / "lib"
    demo = _demo(labels=True)
    with LibraryStore.create(root, _meta()) as s:
        s.add_demo(demo, seed=7, initial_state={"task": "pick", "qpos": [1, 2]})
    with LibraryStore.open(root) as s:
        back = s.get_demo(demo.id)
        assert back == demo  # keyframes, actions, labels (images are not part of equality)
        assert [lab.source for lab in back.skills] == ["ground_truth"] * 3
        img = back.keyframes[1].images["front"]
        assert img.is_file() and img.parent.parent.name == "images" and root in img.parents
        assert s.initial_state(demo.id) == {"task": "pick", "qpos": [1, 2]}
        assert s.demo_seed(demo.id) == 7
        assert s.metadata.codec().voxels == 100 and s.metadata.movable_objects("pick") == ("red_block",)
        assert s.missing_images() == []
    with sqlite3.connect(root / "library.db") as c:
        assert c.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert c.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0] == str(
            SCHEMA_VERSION
        )
    lib = load_library(root)
    assert len(lib) == 1 and lib.movable_objects(lib.demos[0]) == ("red_block",) and lib.codec.voxels == 100


def test_open_errors_say_what_is_wrong(tmp_path):
    with pytest.raises(LibraryNotFoundError, match="dr build-library"):
        LibraryStore.open(tmp_path / "nope")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("hi")
    with pytest.raises(NotALibraryError, match="notes.txt"):
        LibraryStore.open(tmp_path / "foreign")
    (tmp_path / "corrupt").mkdir()
    (tmp_path / "corrupt" / "library.db").write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(LibraryCorruptError, match="not a readable SQLite database"):
        LibraryStore.open(tmp_path / "corrupt")
    (tmp_path / "other").mkdir()
    with sqlite3.connect(tmp_path / "other" / "library.db") as c:
        c.execute("CREATE TABLE t (x)")
    with pytest.raises(NotALibraryError, match="not a D&R library"):
        LibraryStore.open(tmp_path / "other")
    with pytest.raises(NotALibraryError, match="not empty"):
        LibraryStore.create(tmp_path / "foreign", _meta())


def test_newer_schema_is_refused(tmp_path):
    LibraryStore.create(tmp_path / "lib", _meta()).close()
    with sqlite3.connect(tmp_path / "lib" / "library.db") as c:
        c.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    with pytest.raises(LibraryVersionError, match="newer"):
        LibraryStore.open(tmp_path / "lib")


def test_add_is_transactional(store):
    bad = _demo("pick-bad")
    kfs = list(bad.keyframes)
    kfs[2] = Keyframe(**{**kfs[2].__dict__, "images": {"front": np.zeros((4, 4), dtype=np.float32)}})
    with pytest.raises(LibraryError, match="uint8"):
        store.add_demo(Demo(**{**bad.__dict__, "keyframes": tuple(kfs)}))
    assert not store.has_demo("pick-bad") and len(store) == 0
    assert [p.name for p in (store.root / "images").iterdir()] == []
    store.add_demo(_demo())
    with pytest.raises(LibraryError, match="overwrite"):
        store.add_demo(_demo())
    with pytest.raises(LibraryError, match="letters, digits"):
        store.add_demo(_demo("bad/id"))


def test_labels_versions_history_and_conflicts(store):
    store.add_demo(_demo())
    v1 = store.demo_version("pick-0000")
    v2 = store.set_label("pick-0000", 0, "Reach[red_block]", source="ground_truth", expected_version=v1)
    assert v2 == v1 + 1
    v3 = store.set_label(
        "pick-0000", 0, "Move[red_block, bin]", source="human", expected_version=v2, note="fix"
    )
    with pytest.raises(LabelConflictError, match="version 2.*now at version 3") as e:
        store.set_label("pick-0000", 0, "Reach[bin]", source="human", expected_version=v2)
    assert e.value.actual == v3
    with pytest.raises(SkillLabelError, match="Valid verbs"):
        store.set_label("pick-0000", 1, "Grab[red_block]", source="human")
    with pytest.raises(LibraryError, match="segments 0..2"):
        store.set_label("pick-0000", 5, "Reach[bin]", source="human")
    hist = store.label_history("pick-0000")
    assert [(h.old, h.new, h.source) for h in hist] == [
        ("Reach[red_block]", "Move[red_block, bin]", "human"),
        (None, "Reach[red_block]", "ground_truth"),
    ]
    assert hist[0].note == "fix" and hist[0].changed_at > 0
    demo = store.get_demo("pick-0000")
    assert str(demo.skills[0]) == "Move[red_block, bin]" and demo.skills[0].source == "human"


def test_undo_restores_previous_value_and_is_recorded(store):
    store.add_demo(_demo())
    store.set_labels(
        "pick-0000", ["Reach[red_block]", "Grasp[red_block]", "Lift[red_block]"], source="ground_truth"
    )
    store.set_label("pick-0000", 2, "Move[red_block]", source="human")
    undone = store.undo_last("pick-0000")
    assert undone.new == "Move[red_block]" and undone.old == "Lift[red_block]"
    demo = store.get_demo("pick-0000")
    assert str(demo.skills[2]) == "Lift[red_block]" and demo.skills[2].source == "ground_truth"
    assert store.label_history("pick-0000")[0].kind == "undo"
    for _ in range(3):
        store.undo_last("pick-0000")
    assert store.get_demo("pick-0000").skills == (None, None, None)
    assert store.undo_last("pick-0000") is None


def test_list_filters_flags_and_export(store, tmp_path):
    store.add_demo(_demo("pick-0000", labels=True))
    store.add_demo(_demo("pick-0001"))
    store.add_demo(_demo("press-0000", task="press", image=False))
    assert [d.id for d in store.list_demos(task="pick")] == ["pick-0000", "pick-0001"]
    assert [d.id for d in store.list_demos(split="unseen")] == ["press-0000"]
    assert [d.id for d in store.list_demos(labelled=True)] == ["pick-0000"]
    v = store.demo_version("pick-0001")
    v = store.set_flag("pick-0001", True, "gripper slips", expected_version=v)
    with pytest.raises(LabelConflictError):
        store.set_flag("pick-0001", False, expected_version=v - 1)
    flagged = store.list_demos(flagged=True)
    assert [(d.id, d.flag_note) for d in flagged] == [("pick-0001", "gripper slips")]
    assert [d.id for d in store.list_demos(search="PRESS")] == ["press-0000"]
    assert len(store.list_demos(limit=2, offset=1)) == 2
    out = store.export_labels(tmp_path / "labels.json")
    on_disk = json.loads((tmp_path / "labels.json").read_text())
    assert on_disk == out
    assert [lab["text"] for lab in out["demos"]["pick-0000"]["labels"]] == [
        "Reach[red_block]",
        "Grasp[red_block]",
        "Lift[red_block]",
    ]
    with pytest.raises(DemoNotFoundError, match="no demo 'pick-9'"):
        store.get_demo("pick-9")
    store.delete_demo("pick-0001")
    assert not (store.root / "images" / "pick-0001").exists() and len(store) == 2


def test_metadata_lists_tasks_when_one_is_unknown(store):
    with pytest.raises(LibraryError, match="tasks: pick, press"):
        store.metadata.movable_objects("stack")


def test_shipped_library_opens_and_is_labelled():
    from dr_core.data.store import shipped_library_path

    path = shipped_library_path()
    if not (path / "library.db").exists():
        pytest.skip(f"no shipped library at {path}")
    lib = load_library(path)
    assert len(lib) >= 8 and all(d.is_labelled for d in lib)
    assert {t.split for t in lib.metadata.tasks.values()} == {"seen"}
    assert all(d.keyframes[0].images["front"].is_file() for d in lib)
