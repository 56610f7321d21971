"""The default library: a working copy of the shipped one, made on first use."""

from __future__ import annotations

import pytest

from dr_core.data import paths
from dr_core.exceptions import LibraryError


def test_first_use_copies_the_shipped_library(tmp_path, monkeypatch):
    if not (paths.SHIPPED_LIBRARY / "library.db").exists():
        pytest.skip("no shipped library")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("DR_LIBRARY", raising=False)
    lib = paths.default_library_path()
    assert lib == tmp_path / "decompose-recompose" / "library"
    assert (lib / "library.db").exists() and (lib / "images").is_dir()
    from dr_core.data.store import LibraryStore

    with LibraryStore.open(lib) as a, LibraryStore.open(paths.SHIPPED_LIBRARY) as b:
        assert len(a) == len(b)
    assert paths.default_library_path() == lib  # the second call reuses the copy
    with pytest.raises(LibraryError, match="already holds a library"):
        paths.copy_library(paths.SHIPPED_LIBRARY, lib)


def test_dr_library_env(tmp_path, monkeypatch):
    monkeypatch.setenv("DR_LIBRARY", str(tmp_path / "nope"))
    with pytest.raises(LibraryError, match="holds no library"):
        paths.default_library_path()


def test_a_new_shipped_library_replaces_the_copy_and_keeps_the_old_one(tmp_path, monkeypatch):
    if not (paths.SHIPPED_LIBRARY / "library.db").exists():
        pytest.skip("no shipped library")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("DR_LIBRARY", raising=False)
    lib = paths.default_library_path()
    (lib / paths.SHIPPED_STAMP).write_text("an-older-release\n")  # as if an older release made it
    (lib / "my-notes.txt").write_text("edits")
    again = paths.default_library_path()
    assert again == lib and (lib / "library.db").exists()
    assert (lib / paths.SHIPPED_STAMP).read_text().strip() == paths.library_fingerprint(paths.SHIPPED_LIBRARY)
    kept = [p for p in lib.parent.iterdir() if p.name.startswith("library-")]
    assert len(kept) == 1 and (kept[0] / "my-notes.txt").read_text() == "edits"  # nothing lost
    assert paths.default_library_path() == lib and len(list(lib.parent.glob("library-*"))) == 1
