"""Small real libraries and servers for the security tests (no downloads, no mocks of SQLite)."""

from __future__ import annotations

import http.client
import socket
import sqlite3
import sys
from pathlib import Path

import numpy as np
import pytest

from dr_core.data.records import Demo, Keyframe, ObjectState, Pose
from dr_core.data.store import LibraryMetadata, LibraryStore, TaskMeta

REPO = Path(__file__).resolve().parents[2]
if str(REPO) not in sys.path:  # tests.security.payloads for the benchmark and these tests
    sys.path.insert(0, str(REPO))


def make_meta() -> LibraryMetadata:
    tasks = {"pick": TaskMeta(name="pick", objects=("red_block",), movable_objects=("red_block",))}
    return LibraryMetadata(suite="sec", bounds_min=(0.0, -0.5, 0.0), bounds_max=(1.0, 0.5, 1.0), tasks=tasks)


def make_demo(demo_id: str = "pick-0000", k: int = 2) -> Demo:
    rng = np.random.default_rng(0)
    kfs = [
        Keyframe(
            frame=10 * i,
            gripper_pose=Pose(position=(0.4, 0.0, 0.3 - 0.05 * i), quat_wxyz=(0, 1, 0, 0)),
            gripper_open=True,
            scene={"red_block": ObjectState(position=(0.5, 0.0, 0.02))},
            images={"front": rng.integers(0, 255, (8, 8, 3), dtype=np.uint8)},
        )
        for i in range(k + 1)
    ]
    return Demo(id=demo_id, task="pick", variation=0, instruction="pick the red block", keyframes=tuple(kfs))


def make_library(path: Path, demos: int = 1) -> Path:
    with LibraryStore.create(path, make_meta()) as store:
        for i in range(demos):
            store.add_demo(make_demo(f"pick-{i:04d}"))
    return path


@pytest.fixture
def library(tmp_path) -> Path:
    return make_library(tmp_path / "lib")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get(port: int, raw_path: str) -> int:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.request("GET", raw_path)  # sent as is: http.client does not normalise ../
    status = conn.getresponse().status
    conn.close()
    return status


@pytest.fixture(scope="session")
def served(tmp_path_factory):
    root = tmp_path_factory.mktemp("served")
    lib = make_library(root / "lib")
    images = lib / "images" / "pick-0000"
    (images / "unknown.png").write_bytes((images / "kf000_front.png").read_bytes())  # not in the store
    (images / "passwd.png").symlink_to("/etc/passwd")
    (images / "db.png").symlink_to(lib / "library.db")
    (root / "outside.png").write_bytes(b"secret")
    (lib / "images" / "out").symlink_to(root)
    # A stored image path that leaves the image folder (a crafted library.db).
    with sqlite3.connect(lib / "library.db") as c:
        c.execute("INSERT INTO images VALUES ('pick-0000', 1, 'side', '../outside.png')")
        c.execute("INSERT INTO images VALUES ('pick-0000', 2, 'side', 'images/pick-0000/passwd.png')")
    # The dashboard runs in this process (Gradio is imported here anyway): the test process is
    # "the dashboard process" whose SQLite locks a served library.db would drop.
    from tests.security._dashboard import launch

    port = free_port()
    app, store = launch(str(lib), port)
    yield lib, port
    app.close()
    store.close()
