"""``dr rollout``: one episode of a task with a predictor, and the trace summary."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from dr_core.cli.backends import add_backend_arguments, run_from_args
from dr_core.config import DRConfig
from dr_core.data.paths import default_library_path
from dr_core.retrieve.selection import ABLATIONS
from dr_core.rollout import run_episode
from dr_core.run_config import PREDICTORS
from dr_core.workspace import Workspace


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "rollout",
        help="run one episode of a task with a predictor and print the trace",
        description="Plan, retrieve, prompt and act in the embedded MuJoCo suite, re-querying the "
        "predictor when its actions run out, until success or the step limit.",
    )
    p.add_argument(
        "--task", required=True, help="task name (the suite's, or an RLBench task with --env rlbench)"
    )
    p.add_argument(
        "--env",
        default="mujoco",
        choices=["mujoco", "rlbench"],
        help="mujoco: the embedded suite; rlbench: RLBench through CoppeliaSim (manual install)",
    )
    p.add_argument("--library", type=Path, default=None, help="library directory (default: the shipped one)")
    p.add_argument("--predictor", default="icl", choices=PREDICTORS)
    p.add_argument(
        "--ablation",
        default="sa-icl",
        choices=list(ABLATIONS),
        help="the paper's component table: bs, ddl, cdl or sa-icl (the full method); the "
        "recomposer takes its demo selection",
    )
    p.add_argument("--plan", help='use this plan instead of the planner\'s, e.g. "Reach[a], Grasp[a], ..."')
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variation", type=int, default=None)
    p.add_argument("--max-steps", type=int, default=None, help="step limit (default: the task's)")
    p.add_argument(
        "--requery-every",
        type=int,
        default=None,
        help="re-query after k actions (default: when the queue is empty)",
    )
    p.add_argument("--json", type=Path, help="write the whole episode trace to this JSON file")
    add_backend_arguments(p)
    DRConfig.add_cli_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dr_core.decompose.skills import parse_plan
    from dr_core.methods import build

    cfg = run_from_args(args)
    ws = Workspace(args.library or default_library_path(), cfg)
    try:
        env = ws.make_env(args.task, args.env)
        try:
            # The episode's own variation (the one the seed draws when none is given): the
            # oracle plan must be the plan of this episode's instruction.
            started = env.reset(seed=args.seed, variation=args.variation)
            variation = int(env.get_state().get("variation") or 0)
        except BaseException:
            env.close()
            raise
        try:
            _, predictor = build(
                cfg,
                ws,
                plan=parse_plan(args.plan) if args.plan else None,
                task=args.task,
                episode_seed=args.seed,
                variation=variation,
            )
            result = run_episode(
                env,
                predictor,
                seed=args.seed,
                variation=variation,
                started=started,
                max_steps=args.max_steps,
                requery_every=args.requery_every,
            )
        finally:
            env.close()
    finally:
        ws.close()
    for d in result.decisions:
        print(d.trace.summary())
        print()
    print(result.summary())
    if args.json:
        args.json.write_text(json.dumps(result.to_dict(), indent=1))
        print(f"trace written to {args.json}")
    return 0
