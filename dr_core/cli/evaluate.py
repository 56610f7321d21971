"""``dr eval``: a grid of methods on the AGNOSTOS protocol, its report, retrieval quality.

::

    dr eval --grid components --tasks unseen --seeds 3 --episodes 5 --out runs/NAME [--workers N]
            [--predictor recompose|icl] [--planner llm|expert] [--resume] [--ray-address local]
            [--env mujoco|rlbench] [--rotation-rounding floor|round] [--prompt-style xicm]
    dr eval report RUN_DIR            # report.md / report.json / figures, printed as Markdown
    dr eval trace RUN_DIR METHOD TASK EPISODE SEED   # one episode's stored trace (JSON)
    dr eval quality --tasks unseen --episodes 5      # retrieval quality without an LLM
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dr_core.cli.backends import add_backend_arguments, run_from_args
from dr_core.config import DRConfig
from dr_core.data.paths import default_library_path
from dr_core.evaluation.exceptions import EvalError
from dr_core.evaluation.grids import GRIDS
from dr_core.llm.recording import RECORD_MODES
from dr_core.run_config import PREDICTORS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="evaluate a grid of methods on the unseen tasks (AGNOSTOS protocol) and report",
        description="Run every method of an ablation grid on fixed test episodes (stored initial "
        "states, replayed for every method) for several seeds, store each episode's trace in "
        "RUN_DIR/run.db, and write report.md, report.json and figures. Subcommands: report, "
        "trace, quality.",
    )
    _add_options(p)
    p.set_defaults(func=run, eval_action="run")

    s = p.add_subparsers(dest="eval_command", metavar="{report,trace,quality}")
    r = s.add_parser("report", help="write and print a run's report")
    r.add_argument("run_dir", type=Path)
    r.add_argument("--json", action="store_true", help="print report.json instead of the Markdown")
    r.add_argument("--no-figures", action="store_true", help="write the report without plotly figures")
    r.set_defaults(eval_action="report")
    t = s.add_parser("trace", help="print one stored episode's trace as JSON")
    t.add_argument("run_dir", type=Path)
    t.add_argument("method")
    t.add_argument("task")
    t.add_argument("episode", type=int)
    t.add_argument("seed", type=int)
    t.set_defaults(eval_action="trace")
    q = s.add_parser("quality", help="retrieval quality without an LLM (skill-token recall, plan match)")
    _add_options(q)
    q.add_argument("--out-json", type=Path, help="also write the numbers to this JSON file")
    q.set_defaults(eval_action="quality")


def _add_options(p: argparse.ArgumentParser) -> None:
    """The run settings, shared by the run itself and `dr eval quality`."""
    p.add_argument("--out", type=Path, help="the run directory (created, or continued with --resume)")
    p.add_argument("--grid", default="components", help=f"one of: {', '.join(GRIDS)} (default components)")
    p.add_argument("--values", help="comma list replacing the grid's values, e.g. --values 0,10,20")
    p.add_argument(
        "--tasks",
        default="unseen",
        help="a split (unseen, unseen_l1, unseen_l2, unseen_l3, seen, all) or a comma list; read from "
        "the env's task registry (with --env rlbench: the AGNOSTOS lists, no unseen_l3)",
    )
    p.add_argument(
        "--env",
        default="mujoco",
        choices=["mujoco", "rlbench"],
        help="mujoco: the embedded suite; rlbench: the AGNOSTOS tasks through the RLBench adapter "
        "(manual install), same protocol code",
    )
    p.add_argument(
        "--test-set",
        type=Path,
        help="RLBench: stored test episodes (<task>/all_variations/episodes/episode<i>, as "
        "AGNOSTOS) replayed with reset_to_demo; default: scenes drawn from seeds",
    )
    p.add_argument(
        "--pose-jitter-mm",
        type=float,
        default=3.0,
        help="what a seed varies physically: each object's x, y moved by up to this many mm "
        "from the stored scene, per (episode, seed) (default 3; 0: seeds replay one scene, and "
        "deterministic methods then give copies, which the report flags)",
    )
    p.add_argument(
        "--no-oracle-row",
        action="store_true",
        help="with the LLM planner, skip the extra row of the grid's last method on the oracle plan",
    )
    p.add_argument("--seeds", type=int, default=3, help="evaluation seeds (default 3, as AGNOSTOS)")
    p.add_argument("--episodes", type=int, default=25, help="test episodes per task and seed (default 25)")
    p.add_argument("--max-steps", type=int, default=None, help="step limit (default: the task's, 25)")
    p.add_argument("--requery-every", type=int, default=None, help="re-query after k actions")
    p.add_argument("--predictor", default="icl", help=f"one of: {', '.join(PREDICTORS)} (default icl)")
    p.add_argument("--ablation", default="sa-icl", help="ICL ablation of grids that do not vary it")
    p.add_argument("--library", type=Path, default=None, help="library directory (default: the shipped one)")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--ray-address", help="dispatch episodes to Ray: 'local' or a cluster address")
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out, skipping finished episodes"
    )
    p.add_argument("--limit", type=int, default=None, help="stop after this many episodes (resume later)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-figures", action="store_true", help="write the report without plotly figures")
    add_backend_arguments(p)
    DRConfig.add_cli_arguments(p)


def _config(args: argparse.Namespace):
    from dr_core.evaluation.protocol import EvalConfig

    if args.record:
        raise EvalError(
            "dr eval records LLM replies into RUN_DIR/llm itself; drop --record (keep --record-mode)"
        )
    run = run_from_args(args).override(
        library=str((args.library or default_library_path()).resolve()), env=args.env
    )
    return EvalConfig(
        run=run,
        tasks=args.tasks,
        seeds=args.seeds,
        episodes=args.episodes,
        max_steps=args.max_steps,
        requery_every=args.requery_every,
        grid=args.grid,
        grid_values=tuple(v.strip() for v in args.values.split(",") if v.strip()) if args.values else (),
        test_set=str(args.test_set.resolve()) if args.test_set else "",
        pose_jitter_mm=args.pose_jitter_mm,
        oracle_row=not args.no_oracle_row,
    )


def run(args: argparse.Namespace) -> int:
    action = getattr(args, "eval_action", "run")
    if action == "report":
        return _report(args)
    if action == "trace":
        return _trace(args)
    if action == "quality":
        return _quality(args)
    return _run(args)


def _run(args: argparse.Namespace) -> int:
    from dr_core.evaluation.report import to_markdown, write_report
    from dr_core.evaluation.runner import run_evaluation

    if args.out is None:
        raise EvalError("--out RUN_DIR is required to run an evaluation (or use: dr eval report RUN_DIR)")
    if args.record_mode not in RECORD_MODES:
        raise EvalError(f"--record-mode must be one of {', '.join(RECORD_MODES)}")
    cfg = _config(args)
    try:
        outcome = run_evaluation(
            cfg,
            args.out,
            workers=args.workers,
            resume=args.resume,
            record_mode=args.record_mode,
            ray_address=args.ray_address,
            limit=args.limit,
            progress=not args.no_progress,
        )
    except KeyboardInterrupt:
        print(
            f"interrupted: finished episodes are stored in {args.out}; continue with --resume",
            file=sys.stderr,
        )
        raise
    report = write_report(args.out, figures=not args.no_figures)
    print(to_markdown(report))
    print(
        f"{outcome.done} episode(s) run, {outcome.skipped} already stored, {outcome.remaining} left, "
        f"{outcome.wall_s:.0f} s; report in {args.out}/report.md"
    )
    if outcome.ray_nodes:
        ids = ", ".join(n[:12] for n in outcome.ray_nodes)
        print(f"Ray: {len(outcome.ray_nodes)} node(s) ran episodes: {ids}")
    if report.get("figures", {}).get("png_note"):
        print(report["figures"]["png_note"].splitlines()[0])
    return 0


def _report(args: argparse.Namespace) -> int:
    from dr_core.evaluation.report import to_markdown, write_report

    report = write_report(args.run_dir, figures=not args.no_figures)
    print(json.dumps(report, indent=1) if args.json else to_markdown(report))
    return 0


def _trace(args: argparse.Namespace) -> int:
    from dr_core.evaluation.store import RunStore

    with RunStore.open(args.run_dir) as store:
        print(json.dumps(store.trace(args.method, args.task, args.episode, args.seed), indent=1))
    return 0


def _quality(args: argparse.Namespace) -> int:
    from dr_core.evaluation.quality import quality_markdown, retrieval_quality

    cfg = _config(args)
    result = retrieval_quality(cfg)
    print(quality_markdown(result))
    if args.out_json:
        args.out_json.write_text(json.dumps(result, indent=1), encoding="utf-8")
    return 0
