"""The live rollout on a busy machine: how soon Stop ends a step, and the real-time factor the
page tells against the one measured.

    MUJOCO_GL=egl python benchmarks/bench_rollout_live.py [--tick-ms 50] [--crawl-ms 300]

1. Stop: a recompose rollout of ``put_block_on_plate`` whose control ticks (20 ms of sim time
   each) from step 2 on also sleep ``--crawl-ms`` (a step that crawls on a busy machine). Stop
   is pressed once step 2 is under way; prints the seconds from Stop to the episode's end, the
   steps it completed, and whether the stopped run was recorded.
2. Real time: a rollout whose every control tick also sleeps ``--tick-ms``, to the end; prints
   the factor the page told and the one measured here (sim seconds over the steps' wall
   seconds), which should agree, and the bound the sleeps set.

No network; bounded by the step limits (4 and 3 steps).
"""

from __future__ import annotations

import argparse
import re
import shutil
import sqlite3
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

TICK_SIM_S = 0.02


def workspace(tmp: Path):
    from dr_core.run_config import RunConfig
    from dr_core.workspace import Workspace

    shipped = REPO / "assets" / "library"
    lib = tmp / "library"
    shutil.copytree(shipped, lib, ignore=shutil.ignore_patterns("*.db*", "features"))
    src, out = sqlite3.connect(shipped / "library.db"), sqlite3.connect(lib / "library.db")
    src.backup(out)
    src.close()
    out.close()
    return Workspace(lib, RunConfig(planner="expert", encoder="none"))


def busy(ws, tick_s: float, crawl_s: float | None, crawl_from: int = 2) -> threading.Event:
    crawling = threading.Event()
    make = ws.make_env

    def make_env(*args, **kwargs):
        env = make(*args, **kwargs)
        if hasattr(env, "controller"):

            def tick(*_):
                if crawl_s is not None and env.steps_taken >= crawl_from:
                    crawling.set()
                    time.sleep(crawl_s)
                else:
                    time.sleep(tick_s)

            env.controller.hooks.append(tick)
        return env

    ws.make_env = make_env
    return crawling


def bench_stop(tmp: Path, tick_s: float, crawl_s: float) -> None:
    from dr_core.workbench.rollout import RolloutRunner

    ws = workspace(tmp / "stop")
    try:
        crawling = busy(ws, tick_s, crawl_s)
        runner = RolloutRunner(ws)
        job = runner.start("put_block_on_plate", 0, "recompose", max_steps=4)
        if not crawling.wait(timeout=300):
            raise SystemExit(f"step 2 never began: {job.progress()}")
        t = time.perf_counter()
        runner.stop(job)
        job.thread.join(timeout=600)
        took = time.perf_counter() - t
        print(
            f"stop: ended {took:.2f} s after Stop (pressed in step 2); {len(job.steps)} step(s) completed; "
            f"outcome {job.result.outcome if job.result else job.error}; "
            f"recorded: {job.recording.name if job.recording else 'no'}"
        )
    finally:
        ws.close()


def bench_realtime(tmp: Path, tick_s: float) -> None:
    from dr_core.workbench.rollout import RolloutRunner

    ws = workspace(tmp / "rt")
    try:
        busy(ws, tick_s, None)
        runner = RolloutRunner(ws)
        job = runner.start("put_block_on_plate", 0, "recompose", max_steps=3)
        job.thread.join(timeout=600)
        stepping = sum(s.wall_s for s in job.steps)
        told = re.search(r"sim ran at [\d.]+× real time", job.progress())
        print(
            f"real time: the page says {told.group(0) if told else 'nothing'!r}; measured here "
            f"{job.sim_time_s():.2f} s sim / {stepping:.2f} s stepping = "
            f"{job.sim_time_s() / max(stepping, 1e-9):.2f}x "
            f"(at most {TICK_SIM_S / tick_s:.2f}x with the busy ticks)"
        )
    finally:
        ws.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tick-ms", type=float, default=50.0, help="wall ms each 20 ms control tick also takes")
    ap.add_argument("--crawl-ms", type=float, default=300.0, help="wall ms per tick from step 2 on")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-rollout-") as tmp:
        bench_stop(Path(tmp), 0.0, args.crawl_ms / 1000)
        bench_realtime(Path(tmp), args.tick_ms / 1000)


if __name__ == "__main__":
    main()
