"""Foreign SQLite files against the Evaluation tab's endpoints: how many are modified (should be 0).

    python benchmarks/bench_eval_paths.py [--n 40] [--seconds 300]

Serves the real Evaluation tab (real Gradio, loopback only, no login, no --data-root) and
plants ``--n`` foreign files, in turn of five kinds:

- ``outside``: a folder outside the allowed ones holding another application's ``run.db``;
- ``link-db``: a run folder in the runs folder whose ``run.db`` is a symlink to a foreign file;
- ``link-dir``: a run folder that is a symlink to a foreign folder holding a ``run.db``;
- ``inside``: another application's SQLite file as ``run.db`` inside the runs folder (WAL mode);
- ``link-shm``: a real run whose ``run.db-shm`` is a hard link to a foreign file.

Each goes through the endpoints a client can call: ``/eval_refresh`` (the folder, or the runs
folder), then ``/eval_run`` (the run folder) and, for ``outside``, ``/eval_quick_run``. Prints
per kind how many of the last two calls were refused and how many foreign files changed
(SHA-256 before and after).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import os
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

KINDS = ("outside", "link-db", "link-dir", "inside", "link-shm")


def digest(path: Path) -> str:
    """The file's bytes and those of its WAL (where a write to a WAL database lands first)."""
    wal = path.with_name(path.name + "-wal")
    return hashlib.sha256(path.read_bytes() + (wal.read_bytes() if wal.is_file() else b"")).hexdigest()


def foreign_db(path: Path, wal: bool = False) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    c = sqlite3.connect(path)
    if wal:
        c.execute("PRAGMA journal_mode=WAL")
    c.execute("CREATE TABLE accounts (name TEXT, balance REAL)")
    c.execute("INSERT INTO accounts VALUES ('ann', 12.5)")
    c.commit()
    c.close()
    return path


def tiny_run(run_dir: Path) -> Path:
    from dr_core.evaluation import EvalConfig, RunStore
    from dr_core.run_config import RunConfig

    cfg = EvalConfig(run=RunConfig(library="lib", predictor={"kind": "recompose"}), tasks=("close_drawer",))
    RunStore.create(run_dir, cfg, []).close()
    return run_dir


def plant(kind: str, i: int, runs: Path, outside: Path) -> tuple[Path, str, str]:
    """(the foreign file, the folder Refresh is given, the run folder /eval_run is given)."""
    if kind == "outside":
        f = foreign_db(outside / f"o{i}" / "run.db")
        return f, str(outside), str(f.parent)
    if kind == "link-db":
        f = foreign_db(outside / f"l{i}.db")
        (runs / f"l{i}").mkdir()
        (runs / f"l{i}" / "run.db").symlink_to(f)
        return f, str(runs), str(runs / f"l{i}")
    if kind == "link-dir":
        f = foreign_db(outside / f"d{i}" / "run.db")
        (runs / f"d{i}").symlink_to(f.parent)
        return f, str(runs), str(runs / f"d{i}")
    if kind == "inside":
        f = foreign_db(runs / f"i{i}" / "run.db", wal=True)
        return f, str(runs), str(f.parent)
    run = tiny_run(runs / f"h{i}")
    for side in ("run.db-wal", "run.db-shm"):
        (run / side).unlink(missing_ok=True)
    f = outside / f"h{i}.victim"
    f.write_bytes(b"precious " * 4096)
    os.link(f, run / "run.db-shm")
    return f, str(runs), str(run)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=40, help="foreign files to plant (in turn of the five kinds)")
    p.add_argument("--seconds", type=float, default=300.0, help="stop after this long")
    p.add_argument("--refresh-api", default="/eval_refresh", help="the Refresh endpoint's name")
    args = p.parse_args()

    import gradio as gr
    from gradio_client import Client

    from dr_core.workspace import Workspace
    from tests.security.conftest import free_port, make_library
    from ui.context import UIContext
    from ui.tabs import evaluation

    root = Path(tempfile.mkdtemp(prefix="dr-eval-paths-"))
    lib = make_library(root / "lib")
    runs, outside = lib / "runs", root / "outside"
    runs.mkdir()
    outside.mkdir()
    planted = [
        (KINDS[i % len(KINDS)], *plant(KINDS[i % len(KINDS)], i, runs, outside)) for i in range(args.n)
    ]
    before = {f: digest(f) for _, f, _, _ in planted}

    os.environ["DR_RUNS"] = str(runs)
    ws = Workspace(lib)
    with gr.Blocks() as app:
        evaluation.build(UIContext(ws=ws), app)  # no login, no --data-root
    port = free_port()
    app.launch(server_name="127.0.0.1", server_port=port, prevent_thread_lock=True, quiet=True)
    client = Client(f"http://127.0.0.1:{port}/", verbose=False)

    def call(*a: object, api_name: str) -> str:
        """'refused' when the endpoint raised or its status line says it did not do it."""
        try:
            with contextlib.redirect_stderr(io.StringIO()):  # the server logs each refusal's traceback
                out = client.predict(*a, api_name=api_name)
        except Exception:
            return "refused"
        return "refused" if "not done" in str(out[-1] if isinstance(out, tuple) else out) else "done"

    t0 = time.perf_counter()
    stats = {k: {"files": 0, "calls": 0, "refused": 0, "modified": 0} for k in KINDS}
    for kind, f, folder, run in planted:
        if time.perf_counter() - t0 > args.seconds:
            print(f"stopped after {args.seconds:.0f} s")
            break
        s = stats[kind]
        s["files"] += 1
        call(folder, None, api_name=args.refresh_api)  # what it lists decides what /eval_run accepts
        results = [call(run, api_name="/eval_run")]
        if kind == "outside":
            results.append(call(folder, api_name="/eval_quick_run"))
        s["calls"] += len(results)
        s["refused"] += results.count("refused")
        s["modified"] += digest(f) != before[f]
    app.close()
    ws.close()

    print(f"{'kind':10s} {'files':>5s} {'calls':>5s} {'refused':>7s} {'modified':>8s}")
    for k, s in stats.items():
        print(f"{k:10s} {s['files']:5d} {s['calls']:5d} {s['refused']:7d} {s['modified']:8d}")
    total = sum(s["modified"] for s in stats.values())
    files = sum(s["files"] for s in stats.values())
    print(f"foreign files modified: {total} of {files} ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
