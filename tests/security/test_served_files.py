"""The dashboard serves a file by what it opened, never by a path that can alias the database:
a hard link to library.db planted as an image is refused without being opened (so SQLite's
locks in the dashboard process hold and no acknowledged save is lost), ``S/../x`` through a
symlinked folder serves nothing unlisted, and a symlink swapped in for a known image never
leaks its target (a real Gradio server in this process, other ``dr`` processes beside it)."""

from __future__ import annotations

import http.client
import os
import sqlite3
import stat
import subprocess
import sys
from pathlib import Path
from urllib.parse import quote

import pytest

from tests.security.conftest import REPO, free_port, make_library

pytest.importorskip("gradio")

ENV = {**os.environ, "PYTHONPATH": str(REPO), "GRADIO_ANALYTICS_ENABLED": "False"}
SECRET = b"SECRET-not-an-image-" * 8
SQLITE_MAGIC = b"SQLite format 3\x00"

# Another process asks whether any lock is held on the file (F_GETLK for the whole file):
# a dashboard that opened and closed library.db itself has dropped its own.
LOCK_HELD = """
import fcntl, os, struct, sys
fd = os.open(sys.argv[1], os.O_RDWR)
got = fcntl.fcntl(fd, fcntl.F_GETLK, struct.pack("hhqqi", fcntl.F_WRLCK, 0, 0, 0, 0))
print(struct.unpack("hhqqi", got)[0] != fcntl.F_UNLCK)
"""

# The swap: a known image replaced, again and again, by a symlink to a secret and back.
FLIPPER = """
import os, sys
target, secret, original = sys.argv[1:4]
data = open(original, "rb").read()
print("flipping", flush=True)
while True:
    os.symlink(secret, target + ".link")
    os.replace(target + ".link", target)
    with open(target + ".copy", "wb") as f:
        f.write(data)
    os.replace(target + ".copy", target)
"""


def fetch(port: int, path: str, headers: dict[str, str] | None = None, method: str = "GET"):
    """(status, headers, body) of a request for ``/gradio_api/file=<path>``, sent as is."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    conn.request(method, "/gradio_api/file=" + quote(path, safe="/."), headers=headers or {})
    try:
        resp = conn.getresponse()
        try:
            out = resp.status, dict(resp.getheaders()), resp.read()
        except http.client.IncompleteRead as e:  # a body that does not match its Content-Length
            out = -1, dict(resp.getheaders()), e.partial
    except (http.client.HTTPException, ConnectionError) as e:
        out = -1, {}, repr(e).encode()
    finally:
        conn.close()
    return out


def lock_held(path: Path) -> bool:
    out = subprocess.run([sys.executable, "-c", LOCK_HELD, str(path)], capture_output=True, text=True)
    return out.stdout.strip() == "True"


def other_process_edits(lib: Path, source: str) -> None:
    """Another ``dr`` process: open the library, save once, close (the last one out deletes the WAL)."""
    code = (
        "from dr_core.data.store import LibraryStore\n"
        f"s = LibraryStore.open({str(lib)!r})\n"
        f"s.mark_reviewed('pick-0000', source={source!r})\n"
        "s.close()\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, env=ENV, capture_output=True)


@pytest.fixture
def dashboard(tmp_path):
    """A library of two demos, served by the real file guard from this process."""
    from tests.security._dashboard import launch

    lib = make_library(tmp_path / "lib", demos=2)
    port = free_port()
    app, store = launch(str(lib), port)
    yield lib, port
    app.close()
    store.close()


def test_a_hard_link_to_the_database_is_refused_unopened_and_no_acknowledged_save_is_lost(dashboard):
    from gradio_client import Client

    lib, port = dashboard
    client = Client(f"http://127.0.0.1:{port}/", verbose=False)
    assert client.predict("before", api_name="/edit").startswith("saved version")  # the WAL exists
    image = lib / "images" / "pick-0000" / "kf000_front.png"
    image.unlink()
    os.link(lib / "library.db", image)  # a known image path is now another name of library.db

    status, _, body = fetch(port, str(image))
    try:  # the dashboard hands the path to an image component: Gradio copies it into its cache
        shown = Path(client.predict(api_name="/show")).read_bytes()
    except Exception:
        shown = b""  # refused: the image shows as missing
    locked = lock_held(lib / "library.db")  # the dashboard's own SQLite lock survived both
    acked, refused = [], []
    for i in range(6):
        try:
            client.predict(f"dash-{i}", api_name="/edit")
            acked.append(f"dash-{i}")
        except Exception as e:
            refused.append(str(e)[:200])
        other_process_edits(lib, f"dr-{i}")  # opens the library after the dashboard's request
    with sqlite3.connect(lib / "library.db") as c:  # what a later reader finds in the database
        saved = {r[0] for r in c.execute("SELECT source FROM label_history WHERE kind = 'review'")}
    lost = sorted(set(acked) - saved)
    assert (status, SQLITE_MAGIC in body, shown.startswith(SQLITE_MAGIC)) == (404, False, False)
    assert locked, "opening the database in the dashboard process dropped its SQLite locks"
    assert (lost, refused) == ([], [])
    assert {f"dr-{i}" for i in range(6)} <= saved


def test_dotdot_through_a_symlinked_folder_serves_nothing_unlisted(dashboard):
    lib, port = dashboard
    images = lib / "images"
    evil = images / "evil"
    evil.mkdir()
    (evil / "kf000_front.png").write_bytes(SECRET)  # unlisted
    (images / "pick-0000" / "sub").mkdir()
    (evil / "S").symlink_to(images / "pick-0000" / "sub")  # S/.. is pick-0000 on disk
    for path in (f"{evil}/S/../kf000_front.png", f"{images}/pick-0000/sub/../kf000_front.png"):
        status, _, body = fetch(port, path)
        assert (status, SECRET in body) == (404, False), path
    assert fetch(port, f"{images}/pick-0000/kf000_front.png")[0] == 200  # the listed file itself


def test_a_symlink_swapped_in_for_a_known_image_never_leaks_its_target(dashboard, tmp_path):
    lib, port = dashboard
    image = lib / "images" / "pick-0000" / "kf001_front.png"
    original = tmp_path / "original.png"
    original.write_bytes(image.read_bytes())
    secret = tmp_path / "secret.txt"
    secret.write_bytes(SECRET)
    flipper = subprocess.Popen(
        [sys.executable, "-c", FLIPPER, str(image), str(secret), str(original)], stdout=subprocess.PIPE
    )
    try:
        assert flipper.stdout.readline().strip() == b"flipping"
        results = [fetch(port, str(image)) for _ in range(600)]
    finally:
        flipper.kill()
        flipper.wait()
    leaked = sum(SECRET[:20] in body for _, _, body in results)
    served = sum(status == 200 and body == original.read_bytes() for status, _, body in results)
    assert leaked == 0, f"{leaked} of {len(results)} GETs served the symlink's target"
    assert served > 0 and all(status in (200, 404) for status, _, _ in results)


def test_a_known_image_is_served_whole_in_ranges_and_to_head(dashboard):
    lib, port = dashboard
    image = lib / "images" / "pick-0001" / "kf000_front.png"
    data = image.read_bytes()
    status, headers, body = fetch(port, str(image))
    assert (status, body, headers["content-type"]) == (200, data, "image/png")
    assert headers["content-disposition"].startswith("inline")
    status, headers, body = fetch(port, str(image), {"Range": "bytes=1-3"})
    assert (status, body, headers["content-range"]) == (206, data[1:4], f"bytes 1-3/{len(data)}")
    assert fetch(port, str(image), {"Range": f"bytes={len(data)}-"})[0] == 416
    status, headers, body = fetch(port, str(image), method="HEAD")
    assert (status, body, headers["content-length"]) == (200, b"", str(len(data)))
    assert fetch(port, str(image), method="POST")[0] == 405


def test_the_store_never_hands_out_an_image_that_is_its_database(library):
    from dr_core.data.store import LibraryStore

    with LibraryStore.open(library) as store:
        store.mark_reviewed("pick-0000", source="x")  # the WAL exists
        for i, name in enumerate(("library.db", "library.db-wal", "library.db-shm")):
            image = library / "images" / "pick-0000" / f"kf00{i}_front.png"
            image.unlink()
            os.link(library / name, image)
        kfs = store.get_demo("pick-0000").keyframes
        assert all("front" not in kf.images for kf in kfs)
        assert not any(p.parent.name == "pick-0000" for p in store.known_image_files())


def test_open_checked_judges_the_file_it_opened(library, tmp_path):
    from dr_core.data.store import LibraryStore
    from dr_core.data.store.safe_open import FileRefused, open_checked, plain_path

    images = library / "images" / "pick-0000"
    good = images / "kf000_front.png"
    inside = lambda real: real.startswith(str(images))  # noqa: E731
    opened = open_checked(str(good), inside)
    assert opened.file.read() == good.read_bytes() and opened.real == str(good)
    opened.close()
    (tmp_path / "secret").write_bytes(SECRET)
    (images / "link.png").symlink_to(tmp_path / "secret")
    os.link(good, images / "hard.png")
    os.mkfifo(images / "fifo.png")
    cases = {
        "link.png": "not a file this program serves",
        "hard.png": "has 2 hard links",
        "fifo.png": "not a regular file",
        "missing.png": "No such file",
    }
    for name, why in cases.items():
        with pytest.raises(FileRefused, match=why):
            open_checked(str(images / name), inside)
    with LibraryStore.open(library) as store:
        store.mark_reviewed("pick-0000", source="x")
        moved = images / "moved.png"
        os.rename(library / "library.db", moved)  # one link, but the open store's database
        assert lock_held(moved)
        with pytest.raises(FileRefused, match="database file of a library open in this program"):
            open_checked(str(moved), None)
        assert lock_held(moved), "the refusal opened the database and dropped the store's lock"
        os.rename(moved, library / "library.db")
    assert stat.S_ISFIFO(os.lstat(images / "fifo.png").st_mode)
    for bad in ("relative/x.png", f"{images}/../x.png", f"{images}/./x.png", f"{images}//x.png", "/a\x00b"):
        assert not plain_path(bad), bad
    assert plain_path(str(good))


def test_file_requests_need_the_login_when_there_is_one(tmp_path):
    import gradio as gr
    import httpx

    from dr_core.data.store import LibraryStore
    from ui.app import launch_kwargs

    lib = make_library(tmp_path / "lib")
    store = LibraryStore.open(lib)
    from types import SimpleNamespace

    ctx = SimpleNamespace(
        ws=SimpleNamespace(root=store.root, store=store), export_dir=tmp_path / "export", auth_enabled=True
    )
    with gr.Blocks() as app:
        gr.Textbox()
    port = free_port()
    app.launch(
        server_name="127.0.0.1",
        server_port=port,
        prevent_thread_lock=True,
        quiet=True,
        auth=("ana", "secret"),
        **launch_kwargs(ctx),
    )
    try:
        image = lib / "images" / "pick-0000" / "kf000_front.png"
        url = f"http://127.0.0.1:{port}/gradio_api/file={image}"
        with httpx.Client(timeout=60) as c:
            assert c.get(url).status_code == 401
            assert c.post(
                f"http://127.0.0.1:{port}/login", data={"username": "ana", "password": "secret"}
            ).is_success
            got = c.get(url)
            assert (got.status_code, got.content) == (200, image.read_bytes())
    finally:
        app.close()
        store.close()
