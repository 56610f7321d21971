"""Item 1 and 5: no edit is lost when processes share a library, a deleted or replaced database
file stops writes with a clear error, and a full disk or read-only folder says so."""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import sys
import threading
import time
from urllib.parse import quote

import pytest

from dr_core.data.store import (
    LibraryDiskFullError,
    LibraryReadOnlyError,
    LibraryReplacedError,
    LibraryStore,
)
from tests.security.conftest import REPO, make_demo

ENV = {**os.environ, "PYTHONPATH": str(REPO), "GRADIO_ANALYTICS_ENABLED": "False"}


def other_process_edits(lib, source: str, n: int = 1) -> None:
    """Another ``dr`` process: open the library, edit, close (the close may delete the WAL)."""
    code = (
        "import sys\nfrom dr_core.data.store import LibraryStore\n"
        f"for i in range({n}):\n"
        f"    s = LibraryStore.open({str(lib)!r})\n"
        f"    s.mark_reviewed('pick-0000', source=f'{source}-{{i}}')\n"
        "    s.close()\n"
        "    print('saved', i, flush=True)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO, env=ENV, capture_output=True)


def test_a_deleted_wal_file_stops_writes_instead_of_losing_them(library):
    store = LibraryStore.open(library)
    store.mark_reviewed("pick-0000", source="first")
    # What serving library.db from this process did: a plain open + close drops SQLite's locks...
    with open(library / "library.db", "rb") as f:
        f.read(100)
    other_process_edits(library, "other")  # ... so the other process's close deletes the WAL
    assert not (library / "library.db-wal").exists()
    with pytest.raises(LibraryReplacedError, match="library.db-wal was deleted by another process"):
        store.mark_reviewed("pick-0000", source="lost?")
    with pytest.raises(LibraryReplacedError):  # and stays refused
        store.set_flag("pick-0000", True)
    store.close()
    with LibraryStore.open(library) as fresh:  # reopened: nothing acknowledged is missing
        sources = {e.source for e in fresh.label_history("pick-0000")}
        assert {"first", "other-0"} <= sources and "lost?" not in sources
        assert fresh._conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_a_replaced_database_file_stops_writes(library, tmp_path):
    store = LibraryStore.open(library)
    shutil.copy(library / "library.db", tmp_path / "copy.db")
    os.replace(tmp_path / "copy.db", library / "library.db")
    with pytest.raises(LibraryReplacedError, match="library.db was replaced"):
        store.mark_reviewed("pick-0000", source="x")
    store.close()


def test_without_lock_loss_the_wal_stays_and_writes_go_on(library):
    with LibraryStore.open(library) as store:
        other_process_edits(library, "other", 2)
        assert (library / "library.db-wal").exists()
        assert store.mark_reviewed("pick-0000", source="mine") == 4


def test_dashboard_dr_processes_and_file_requests_lose_no_edit(served):
    """The issue's setup: a dashboard process saving through its API while `dr` processes
    open, edit and close the library and clients request library.db and its WAL file."""
    from gradio_client import Client

    from tests.security.conftest import get

    library, port = served
    with sqlite3.connect(library / "library.db") as c:
        before = c.execute("SELECT version FROM demos WHERE id = 'pick-0000'").fetchone()[0]
    client = Client(f"http://127.0.0.1:{port}/", verbose=False)
    saved: list[str] = []
    statuses: list[int] = []
    stop = threading.Event()

    def requests() -> None:
        while not stop.is_set():
            for name in ("library.db", "library.db-wal", "library.db-shm"):
                statuses.append(get(port, "/gradio_api/file=" + quote(str(library / name))))
            time.sleep(0.01)

    def writer(k: int) -> None:
        other_process_edits(library, f"dr{k}", 15)

    threads = [threading.Thread(target=requests)] + [
        threading.Thread(target=writer, args=(k,)) for k in range(2)
    ]
    for t in threads:
        t.start()
    for i in range(25):
        out = client.predict(f"dash-{i}", api_name="/edit")
        assert out.startswith("saved version")
        saved.append(f"dash-{i}")
    for t in threads[1:]:
        t.join(120)
    stop.set()
    threads[0].join(10)
    assert statuses and set(statuses) <= {403, 404}
    expected = set(saved) | {f"dr{k}-{i}" for k in range(2) for i in range(15)}
    with sqlite3.connect(library / "library.db") as c:
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        got = {r[0] for r in c.execute("SELECT source FROM label_history WHERE kind = 'review'")}
        version = c.execute("SELECT version FROM demos WHERE id = 'pick-0000'").fetchone()[0]
    assert expected - got == set(), "edits lost"
    assert version == before + len(expected)


def test_a_full_disk_is_reported_as_such(library):
    with LibraryStore.open(library) as store:
        pages = store._conn.execute("PRAGMA page_count").fetchone()[0]
        store._conn.execute(f"PRAGMA max_page_count = {pages}")  # SQLite's own SQLITE_FULL path
        with pytest.raises(LibraryDiskFullError, match="is full"):
            store.add_demo(make_demo("pick-0001", k=40))
        assert not store.has_demo("pick-0001")


def test_a_read_only_folder_is_reported_as_read_only_not_corrupt(library):
    # Root ignores permission bits, so make the folder and its files immutable instead.
    for name in ("library.db-wal", "library.db-shm"):
        (library / name).unlink(missing_ok=True)
    files = [library / "library.db", library]
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", *map(str, files)]).returncode:
        pytest.skip("chattr +i is not available here")
    try:
        with pytest.raises(LibraryReadOnlyError, match="read-only") as e:
            LibraryStore.open(library).mark_reviewed("pick-0000", source="x")
        assert "rebuild" not in str(e.value) and "corrupt" not in str(e.value)
    finally:
        subprocess.run(["chattr", "-i", *map(str, files)])
