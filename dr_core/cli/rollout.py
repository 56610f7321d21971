"""``dr rollout``: one episode of a task with a predictor, and the trace summary."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from dr_core.config import DRConfig
from dr_core.data.paths import default_library_path
from dr_core.methods import ABLATIONS, PLANNERS, PREDICTORS, llm_settings
from dr_core.prompting import PROMPT_STYLES
from dr_core.rollout import run_episode
from dr_core.workspace import BackendConfig, Workspace


def add_backend_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("backends")
    g.add_argument(
        "--llm", default="embedded", help="embedded (default, offline), llama-cpp, transformers, openai"
    )
    g.add_argument(
        "--llm-model",
        help="model id or local folder (transformers), .gguf file (llama-cpp), served name (openai); "
        "embedded: tuned (default, the shipped LoRA adapter), untuned, or a dr train-embedded --out folder",
    )
    g.add_argument(
        "--llm-runtime",
        default="auto",
        choices=["auto", "llama-cpp", "transformers"],
        help="runtime of the embedded model (auto: llama.cpp when installed)",
    )
    g.add_argument("--llm-base-url", help="OpenAI-compatible endpoint, e.g. http://127.0.0.1:8000/v1")
    g.add_argument("--record", type=Path, help="record LLM replies to (or replay them from) this .jsonl file")
    g.add_argument(
        "--record-mode",
        default="auto",
        choices=["auto", "record", "replay"],
        help="auto: replay what is recorded, ask the model otherwise; replay: never ask the model",
    )
    g.add_argument(
        "--encoder",
        default="efficientnet-lite0",
        help="visual encoder: efficientnet-lite0 (default), dinov3[:PATH], dinov2, clip, none",
    )
    g.add_argument(
        "--planner",
        default="llm",
        choices=PLANNERS,
        help="llm (default): the planning agent on the LLM, with the nearest library demos as "
        "examples; expert: the ORACLE PLAN, the scripted expert's own labels for this episode "
        "(an upper bound no real planner has; reports mark it 'oracle plan')",
    )
    g.add_argument(
        "--prompt-style",
        default=None,
        choices=PROMPT_STYLES,
        help="ICL prompt: skill_augmented (the paper, sec. 3.4) or xicm (X-ICM's exact strings: "
        "its system prompt and ['instruction': l, {obj: [x, y, z]}]>[[...]] lines, no other "
        "field); default: by ablation (sa-icl skill_augmented, bs/ddl/cdl xicm)",
    )


def backends_from_args(args: argparse.Namespace) -> BackendConfig:
    llm = llm_settings(
        args.llm,
        model=args.llm_model,
        base_url=args.llm_base_url,
        runtime=args.llm_runtime,
        record_path=getattr(args, "record", None),
        record_mode=args.record_mode,
    )
    return BackendConfig(llm=llm, encoder=args.encoder, planner=args.planner)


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
    from dr_core.methods import build, method_view, parse_method, session_method
    from dr_core.skills import parse_plan

    cfg = DRConfig.from_cli(args)
    ws = Workspace(args.library or default_library_path(), cfg, backends_from_args(args))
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
            method = session_method(parse_method(f"{args.predictor}/{args.ablation}"), ws)
            method = replace(method, prompt_style=args.prompt_style)
            _, predictor = build(
                method,
                method_view(method, ws),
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
