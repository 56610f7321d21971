"""Expert success per task of a split over N seeds: the bar a task's expert must clear (>= 95%)
before the task joins the benchmark.

    python benchmarks/bench_expert_success.py                       # unseen_l3, 50 seeds
    python benchmarks/bench_expert_success.py --tasks unseen_l2 --seeds 20

Seeds 0..N-1, each with the variation its reset draws (as ``bench_sim.py`` runs the experts);
a failed seed prints why (a step that failed, or all steps ran and the task was not solved).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time

import numpy as np
from bench_sim import expert_success

from dr_core.envs import SPLITS, task_info, task_names

BAR = 0.95


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=50)
    p.add_argument(
        "--tasks", default="unseen_l3", help=f"a split ({', '.join(SPLITS)}) or comma-separated names"
    )
    args = p.parse_args()
    names = task_names(args.tasks) if args.tasks in SPLITS else [n.strip() for n in args.tasks.split(",")]
    print("$ " + shlex.join(["python", "benchmarks/bench_expert_success.py", *sys.argv[1:]]))
    print(
        f"expert success over {args.seeds} seeds (seeds 0..{args.seeds - 1}, the variation each reset draws)"
    )
    print(f"{'task':34s} {'level':>5s} {'success':>9s} {'rate':>7s} {'wall s':>7s}")
    rates = []
    t_all = time.perf_counter()
    for name in names:
        info = task_info(name)
        t = time.perf_counter()
        ok, _, _, _, notes = expert_success(name, args.seeds)
        rate = ok / args.seeds
        rates.append(rate)
        level = "seen" if info.level is None else f"L{info.level}"
        wall = time.perf_counter() - t
        print(f"{name:34s} {level:>5s} {ok:4d}/{args.seeds:<4d} {100 * rate:6.1f}% {wall:7.1f}", flush=True)
        for n in notes[:3]:
            print(f"    {n}")
    below = [n for n, r in zip(names, rates, strict=True) if r < BAR]
    print(
        f"{len(names)} tasks: mean {100 * np.mean(rates):.1f}%, min {100 * min(rates):.1f}%; "
        f"at >= {100 * BAR:.0f}%: {len(names) - len(below)} of {len(names)}"
        + (f"; below: {', '.join(below)}" if below else "")
        + f" ({time.perf_counter() - t_all:.0f} s)"
    )
    return 1 if below else 0


if __name__ == "__main__":
    raise SystemExit(main())
