"""Item 1 and 4: the dashboard serves only images the store knows, never library.db or its
WAL, never ``../`` or symlinks out of the image folder (a real Gradio server in a process)."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import quote

import pytest

from tests.security.conftest import get

pytest.importorskip("gradio")


REFUSED = [
    "{lib}/library.db",
    "{lib}/library.db-wal",
    "{lib}/library.db-shm",
    "{lib}/images/../library.db",
    "{lib}/images/pick-0000/../../library.db",
    "{lib}/images/%2e%2e/library.db",
    "{lib}/images/pick-0000/db.png",
    "{lib}/images/pick-0000/passwd.png",
    "{lib}/images/pick-0000/unknown.png",
    "{lib}/images/out/outside.png",
    "{lib}/../outside.png",
    "/etc/passwd",
    "{lib}/images",
]


def test_known_image_is_served(served):
    lib, port = served
    assert get(port, "/gradio_api/file=" + quote(f"{lib}/images/pick-0000/kf000_front.png")) == 200


@pytest.mark.parametrize("route", ["/gradio_api/file=", "/gradio_api/file/"])
@pytest.mark.parametrize("template", REFUSED)
def test_database_and_paths_out_of_the_image_folder_are_refused(served, route, template):
    lib, port = served
    path = template.format(lib=lib)
    raw = route + (path if "%" in path else quote(path, safe="/."))
    assert get(port, raw) in (403, 404), raw


def test_stored_paths_leaving_the_image_folder_are_not_handed_out(served):
    from dr_core.data.store import LibraryStore

    lib, _ = served
    with LibraryStore.open(lib) as store:
        kfs = store.get_demo("pick-0000").keyframes
        known = store.known_image_files()
    assert "side" not in kfs[1].images and "side" not in kfs[2].images  # ../outside.png, symlink out
    assert all(p.is_relative_to((lib / "images").resolve()) for p in known) and len(known) == 3


def test_a_gradio_copy_of_a_shown_image_is_served(served):
    from gradio_client import Client

    lib, port = served
    result = Client(f"http://127.0.0.1:{port}/", verbose=False).predict(api_name="/show")
    # The client fetched the dashboard's cached copy through the guarded file route.
    assert Path(result).read_bytes()[:4] == b"\x89PNG"
