"""The evaluation harness: episodes per second in this process and across worker processes.

    python benchmarks/bench_eval.py [--tasks unseen_l1] [--episodes 3] [--workers 1 2]

Runs the recomposer's component grid (no model) on a private copy of the shipped library, once
per worker count, into fresh run directories, and prints wall time, episodes per second and
whether every worker count gave the same table.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from dr_core.data.paths import SHIPPED_LIBRARY, copy_library
    from dr_core.evaluation import EvalConfig, RunStore, run_evaluation
    from dr_core.run_config import RunConfig

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="unseen_l1")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-eval-"))
    library = copy_library(SHIPPED_LIBRARY, tmp / "library")
    cfg = EvalConfig(
        run=RunConfig(
            library=str(library), planner="expert", encoder="none", predictor={"kind": "recompose"}
        ),
        tasks=args.tasks,
        seeds=args.seeds,
        episodes=args.episodes,
    )
    tables = {}
    print(f"{'workers':>7}  {'episodes':>8}  {'wall s':>7}  {'ep/s':>6}  success")
    for w in args.workers:
        run = tmp / f"run-w{w}"
        t = time.perf_counter()
        out = run_evaluation(cfg, run, workers=w, progress=False)
        wall = time.perf_counter() - t
        with RunStore.open(run) as store:
            tables[w] = sorted((r.key, r.success, r.outcome) for r in store.rows())
        print(f"{w:>7}  {out.done:>8}  {wall:>7.1f}  {out.done / wall:>6.2f}  {out.successes}/{out.done}")
    same = len({tuple(t) for t in tables.values()}) == 1
    print(f"same table for every worker count: {same}")


if __name__ == "__main__":
    main()
