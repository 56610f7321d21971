"""The store's image-path check (the fast listing check must agree with realpath on every path
shape) and the split store's public API (every old import and method still there)."""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from dr_core.data.records import Demo, Keyframe, Pose
from dr_core.data.store import LibraryMetadata, LibraryStore, TaskMeta


def _meta() -> LibraryMetadata:
    task = TaskMeta(name="pick", objects=("red_block",), movable_objects=("red_block",))
    return LibraryMetadata(suite="t", bounds_min=(0, -0.5, 0), bounds_max=(1, 0.5, 1), tasks={"pick": task})


def _demo(demo_id: str) -> Demo:
    img = np.zeros((8, 8, 3), dtype=np.uint8)
    kfs = [
        Keyframe(
            frame=i,
            gripper_pose=Pose(position=(0.5, 0, 0.3), quat_wxyz=(1, 0, 0, 0)),
            gripper_open=True,
            images={"front": img},
        )
        for i in range(2)
    ]
    return Demo(id=demo_id, task="pick", variation=0, instruction="pick", keyframes=tuple(kfs))


def _realpath_inside(store: LibraryStore, rel: str) -> str | None:
    """The reference: the full check, realpath of every path."""
    images = os.path.realpath(store.root / "images") + os.sep
    target = os.path.realpath(store.root / rel)
    return target if target.startswith(images) else None


@pytest.fixture
def lib(tmp_path):
    root = tmp_path / "lib"
    store = LibraryStore.create(root, _meta())
    store.add_demo(_demo("d0"))
    store.add_demo(_demo("d1"))
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "secret.png").write_bytes(b"secret")
    images = root / "images"
    (images / "d0" / "out.png").symlink_to(outside / "secret.png")  # a file symlink out
    (images / "d0" / "alias.png").symlink_to(images / "d1" / "kf000_front.png")  # one staying inside
    (images / "linked").symlink_to(outside)  # a demo folder that is a symlink out
    (images / "inner").symlink_to(images / "d1")  # a demo folder symlink staying inside
    (images / "flat.png").write_bytes(b"x")  # a file where a demo folder is expected
    yield store, outside
    store.close()


SHAPES = [
    "images/d0/kf000_front.png",
    "images/d0/kf001_front.png",
    "images/d0/missing.png",  # a missing file inside still resolves inside
    "images/nodemo/missing.png",  # so does one under a missing folder
    "images/d0/out.png",
    "images/d0/alias.png",
    "images/linked/secret.png",
    "images/inner/kf000_front.png",
    "images/flat.png/x.png",
    "images/d0/../../library.db",
    "images/../library.db",
    "images/./d0/kf000_front.png",
    "images//d0/kf000_front.png",
    "../outside/secret.png",
    "library.db",
]


@pytest.mark.parametrize("rel", SHAPES)
def test_the_fast_check_agrees_with_realpath(lib, rel):
    store, _ = lib
    got = store._image_inside(rel)
    want = _realpath_inside(store, rel)
    assert (None if got is None else str(got)) == want


def test_paths_leaving_the_folder_are_refused_and_absolute_ones_too(lib):
    store, outside = lib
    for rel in (
        "images/d0/out.png",
        "images/linked/secret.png",
        "../outside/secret.png",
        str(outside / "secret.png"),
        "",
        "images/d0/\x00.png",
    ):
        assert store._image_inside(rel) is None, rel
    assert store._image_inside(None) is None


def test_a_symlink_planted_after_a_first_read_is_seen(lib):
    """Folder listings are not cached across calls: a file swapped for a symlink out is refused
    on the next read, as with realpath."""
    store, outside = lib
    before = store.get_demo("d1").keyframes[0].images
    assert "front" in before
    f = store.root / "images" / "d1" / "kf000_front.png"
    f.unlink()
    f.symlink_to(outside / "secret.png")
    assert "front" not in store.get_demo("d1").keyframes[0].images
    assert f.resolve() not in store.known_image_files()


def test_get_demo_and_known_files_drop_only_paths_that_leave(lib):
    store, _ = lib
    with sqlite3.connect(store.root / "library.db") as c:
        c.execute("INSERT INTO images VALUES ('d0', 0, 'side', 'images/d0/out.png')")
        c.execute("INSERT INTO images VALUES ('d0', 1, 'side', 'images/d0/alias.png')")
        c.execute("INSERT INTO images VALUES ('d0', 1, 'wrist', '../outside/secret.png')")
    kfs = store.get_demo("d0").keyframes
    assert set(kfs[0].images) == {"front"}  # the symlink out is dropped
    assert set(kfs[1].images) == {"front", "side"}  # a symlink staying inside is kept
    known = store.known_image_files()
    real_images = Path(os.path.realpath(store.root / "images"))
    assert all(p.is_relative_to(real_images) for p in known)
    assert real_images / "d1" / "kf000_front.png" in known  # alias.png resolved to its target
    assert len(known) == 4


def test_the_split_store_keeps_every_name_and_method():
    import dr_core.data.store as store_pkg

    for name in (
        "DB_NAME",
        "IMAGES_DIR",
        "IMAGE_FORMATS",
        "SCHEMA_VERSION",
        "FORMAT_NAME",
        "DemoNotFoundError",
        "DemoSummary",
        "LabelConflictError",
        "LabelHistoryEntry",
        "Library",
        "LibraryCorruptError",
        "LibraryDiskFullError",
        "LibraryMetadata",
        "LibraryNotFoundError",
        "LibraryReadOnlyError",
        "LibraryReplacedError",
        "LibraryStore",
        "LibraryVersionError",
        "NotALibraryError",
        "TaskMeta",
        "_check_id",
        "load_library",
        "shipped_library_path",
    ):
        assert hasattr(store_pkg, name), name
    methods = {
        "create",
        "open",
        "close",
        "metadata",
        "update_metadata",
        "add_demo",
        "has_demo",
        "demo_ids",
        "get_demo",
        "demos",
        "demo_version",
        "demo_seed",
        "initial_state",
        "delete_demo",
        "list_demos",
        "set_labels",
        "set_label",
        "label_history",
        "undo_last",
        "redo_last",
        "mark_reviewed",
        "reviewed_ids",
        "set_flag",
        "export_labels",
        "known_image_files",
        "missing_images",
        "_image_inside",
        "_tx",
        "_check_files",
        "__len__",
        "__enter__",
        "__exit__",
    }
    assert methods <= set(dir(LibraryStore))
    assert (store_pkg.shipped_library_path() / "library.db").is_file()
