"""Predictors on the embedded suite: decision latency by phase, prompt tokens per section, and
success per unseen task.

    python benchmarks/bench_predictors.py [--predictors recompose icl] [--seeds 5] [--planner expert]
                                          [--tasks close_drawer ...] [--llm-seeds 2]

The recomposer runs every unseen task x ``--seeds`` seeds. The ICL predictor (the full method,
skill-augmented, on the embedded SmolLM2-135M) is slow on a 2-core CPU, so it runs
``--llm-seeds`` seeds per task unless told otherwise. Runs on a private copy of the shipped
library.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    from dr_core.data.paths import SHIPPED_LIBRARY, copy_library
    from dr_core.envs import task_info, task_names
    from dr_core.methods import build_planner, build_predictor, choose
    from dr_core.rollout import run_episode
    from dr_core.run_config import RunConfig
    from dr_core.workspace import Workspace

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--predictors", nargs="+", default=["recompose", "icl"], choices=["recompose", "icl"])
    ap.add_argument("--tasks", nargs="*", default=None, help="default: every unseen task")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--llm-seeds", type=int, default=2, help="seeds per task for the ICL predictor")
    ap.add_argument("--planner", default="expert", choices=["expert", "llm"])
    ap.add_argument("--encoder", default="efficientnet-lite0")
    ap.add_argument("--max-steps", type=int, default=None)
    args = ap.parse_args()

    lib = copy_library(SHIPPED_LIBRARY, Path(tempfile.mkdtemp()) / "library")
    ws = Workspace(lib, RunConfig(planner=args.planner, encoder=args.encoder))
    tasks = args.tasks or task_names("unseen")
    for kind in args.predictors:
        seeds = args.seeds if kind == "recompose" else args.llm_seeds
        print(
            f"\n== {kind} ({'LLM-free' if kind == 'recompose' else 'embedded SmolLM2-135M, sa-icl'}), "
            f"planner {args.planner}, {seeds} seed(s) per task"
        )
        phases: dict[str, list[float]] = defaultdict(list)
        tokens: dict[str, list[int]] = defaultdict(list)
        table = []
        for task in tasks:
            wins, outcomes, t0 = 0, [], time.perf_counter()
            for seed in range(seeds):
                method = choose(kind, ws.run)
                pred = build_predictor(method, ws, build_planner(method, ws, task=task, seed=seed))
                env = ws.make_env(task, cameras=("front",))
                try:
                    res = run_episode(env, pred, seed=seed, max_steps=args.max_steps)
                finally:
                    env.close()
                wins += res.success
                outcomes.append(res.outcome)
                for d in res.decisions:
                    for k, v in d.trace.timings_s.items():
                        phases[k].append(v)
                    if d.trace.prompt and kind == "icl":
                        _count_sections(ws, d.trace.prompt, tokens)
            info = task_info(task)
            table.append((task, info.level, wins, seeds, time.perf_counter() - t0, outcomes))
            if len(table) == 1:
                print(f"{'task':<28} {'level':>5} {'success':>8}  {'s/episode':>9}  outcomes")
            task, level, wins, n, wall, outs = table[-1]
            print(f"{task:<28} {level!s:>5} {wins:>3}/{n:<4} {wall / n:>9.1f}  {', '.join(outs)}", flush=True)
        for lvl in (1, 2):
            rows = [t for t in table if t[1] == lvl]
            if rows:
                rate = 100 * sum(r[2] for r in rows) / sum(r[3] for r in rows)
                print(f"Level-{lvl} mean success: {rate:.1f}%")
        print(
            "decision latency by phase (median ms): "
            + ", ".join(f"{k} {statistics.median(v) * 1e3:.1f}" for k, v in phases.items())
        )
        if tokens:
            print(
                "prompt tokens per section (median, SmolLM2 tokenizer): "
                + ", ".join(f"{k} {int(statistics.median(v))}" for k, v in tokens.items())
            )
    ws.close()


def _count_sections(ws, prompt: dict, out: dict) -> None:
    count = getattr(ws.llm(), "count_tokens", None)
    if count is None:
        return
    demo_tokens = 0
    for s in prompt["sections"]:
        n = count(s["text"])
        if s["kind"] == "demo":
            demo_tokens += n
            out["per demo"].append(n)
        else:
            out[s["kind"]].append(n)
    out["all demos"].append(demo_tokens)


if __name__ == "__main__":
    main()
