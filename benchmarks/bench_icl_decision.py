"""One ICL decision of the embedded model, as the dashboard and ``dr eval`` make it: the plan,
the dual-library retrieval, the prompt and the LLM reply, timed per phase, tuned vs untuned.

    python benchmarks/bench_icl_decision.py                       # 4 unseen tasks x 2 seeds, ~6 minutes
    python benchmarks/bench_icl_decision.py --tasks close_fridge,phone_on_base --models tuned
    python benchmarks/bench_icl_decision.py --decoder token    # llama-cpp-python's own loop
    python benchmarks/bench_icl_decision.py --prefix-cache off # every prompt prefilled whole
    python benchmarks/bench_icl_decision.py --top-logprobs 5   # the heat strip's request

Prints per decision: the model, task, seed, demos, the planner's and the ICL reply's prompt
tokens (of them, cached) with their prefill and decode seconds, the seconds of each phase, and
whether the reply parsed; then the medians per model, for a task's first seed (cold: only the
system prompts can be cached) and its later seeds (warm: the same scene, whose planner examples
and demos are cached). The first decision of a model includes loading it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dr_core.llm.threads import apply_openmp_env  # noqa: E402

apply_openmp_env()  # passive OpenMP waits, set before anything loads libgomp (torch does)

from dr_core.data.paths import shipped_library_path  # noqa: E402
from dr_core.llm import Completion  # noqa: E402
from dr_core.llm.llama_cpp_local import FAST_GREEDY_ENV  # noqa: E402
from dr_core.llm.logprobs import MAX_TOP_LOGPROBS, LogprobsClient  # noqa: E402
from dr_core.methods import build_planner, build_predictor, choose  # noqa: E402
from dr_core.recompose.predictors import PredictorQuery  # noqa: E402
from dr_core.retrieve.planner.agent import llm_call  # noqa: E402
from dr_core.run_config import RunConfig  # noqa: E402
from dr_core.workspace import Workspace  # noqa: E402

TASKS = "put_rubbish_in_bin,close_fridge,phone_on_base,take_lid_off_saucepan"


@dataclass(frozen=True)
class Phases:
    """The LLM requests of one phase (the planner's, one per clause; the ICL reply)."""

    prompt_tokens: int
    cached_tokens: int
    prefill_s: float
    decode_s: float

    def text(self) -> str:
        return f"{self.prompt_tokens} ({self.cached_tokens}) {self.prefill_s:.1f} + {self.decode_s:.1f}"


@dataclass(frozen=True)
class Row:
    demos: int
    plan_s: float
    plan_phases: Phases
    retrieval_s: float
    llm_s: float
    icl_phases: Phases
    total_s: float
    parsed: str

    def text(self) -> str:
        return (
            f"{self.demos} | {self.plan_phases.text()} | {self.icl_phases.text()} | {self.plan_s:.1f} | "
            f"{self.retrieval_s:.2f} | {self.llm_s:.1f} | {self.total_s:.1f} | {self.parsed}"
        )


def phases(calls) -> Phases:
    """Prompt and cached tokens, prefill and decode seconds, summed over a phase's requests (a
    request whose backend does not time its prefill counts as all decode)."""
    prefill = sum(c["prefill_s"] or 0.0 for c in calls)
    latency = sum(c["latency_s"] for c in calls)
    return Phases(
        sum(c["prompt_tokens"] or 0 for c in calls),
        sum(c["cached_prefix_tokens"] or 0 for c in calls),
        prefill,
        latency - prefill,
    )


def decide(method, view, task: str, seed: int, top_logprobs: int = 0) -> Row:
    """One decision at the reset of ``task``'s episode ``seed``, as a rollout makes it."""
    env = view.make_env(task)
    try:
        descriptions, obs = env.reset(seed=seed)
        planner = build_planner(method, view, task=task, seed=seed)
        predictor = build_predictor(method, view, planner)
        if top_logprobs:
            predictor.llm = LogprobsClient(predictor.llm, top_logprobs)
        t = time.perf_counter()
        d = predictor.predict(PredictorQuery(instruction=descriptions[0], observation=obs))
        total = time.perf_counter() - t
    finally:
        env.close()
    tr = d.trace
    s = tr.timings_s
    last = getattr(planner, "last_plan", None)
    return Row(
        demos=tr.demos_in_prompt or 0,
        plan_s=s.get("plan", 0.0),
        plan_phases=phases(last.calls if last is not None else ()),
        retrieval_s=s.get("retrieval", 0.0),
        llm_s=s.get("llm", float("nan")),
        icl_phases=phases([llm_call(Completion.from_dict(tr.llm))] if tr.llm else []),
        total_s=total,
        parsed="yes" if d.ok else "no: " + (tr.error or d.failure),
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=TASKS)
    ap.add_argument(
        "--models", default="tuned,untuned", help="embedded models: tuned, untuned, or a run folder"
    )
    ap.add_argument(
        "--seeds",
        default="0,1",
        help="episode seeds per task: the first finds the task cold, the later ones the same "
        "scene with its prompt prefixes cached (as a grid's next seed, or a user's next Run)",
    )
    ap.add_argument(
        "--decoder",
        choices=("batched", "token"),
        default="batched",
        help="greedy decoding several tokens per pass (the default) or a token at a time",
    )
    ap.add_argument(
        "--top-logprobs",
        type=int,
        default=0,
        help="ask the ICL reply for k alternatives per token, as the Retrieval tab's heat strip does",
    )
    ap.add_argument(
        "--prefix-cache",
        choices=("on", "off"),
        default="on",
        help="reuse saved KV states of shared prompt prefixes (on), or prefill every prompt whole",
    )
    args = ap.parse_args()
    # Read by every llama.cpp client, the planner's worker process included (it inherits it).
    os.environ[FAST_GREEDY_ENV] = "1" if args.decoder == "batched" else "0"
    print(f"decoder: {args.decoder}; top logprobs: {args.top_logprobs or 'none'}")
    try:
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--seeds takes integers separated by commas, e.g. 0,1; got {args.seeds!r}")
    if not seeds:
        ap.error("--seeds needs at least one seed, e.g. 0,1")
    if not 0 <= args.top_logprobs <= MAX_TOP_LOGPROBS:
        ap.error(f"--top-logprobs must be in 0..{MAX_TOP_LOGPROBS}, got {args.top_logprobs}")
    rows: dict[tuple[str, bool], list[Row]] = {}
    print(
        "model | task | seed | task seen | demos | plan: tokens (cached) prefill s + decode s | "
        "ICL: tokens (cached) prefill s + decode s | plan s | retrieval s | llm s | total s | parsed"
    )
    for model in [m.strip() for m in args.models.split(",") if m.strip()]:
        # A workspace (and so a planner process) per model: the second model must not find the
        # first one's plan prompts warm in the planner's prefix cache.
        ws = Workspace(shipped_library_path(), RunConfig(planner="llm"))
        try:
            llm = {"backend": "embedded", "model": model, "prefix_cache": args.prefix_cache == "on"}
            method = choose("sa-icl", ws.run).override(llm=llm)
            view = ws.derive(method)
            for task in [t.strip() for t in args.tasks.split(",") if t.strip()]:
                for n, seed in enumerate(seeds):
                    row = decide(method, view, task, seed, args.top_logprobs)
                    rows.setdefault((model, n > 0), []).append(row)
                    print(f"{model} | {task} | {seed} | {'cold' if n == 0 else 'warm'} | {row.text()}")
        finally:
            ws.close()
    print(f"prefix cache {args.prefix_cache}; medians over the tasks:")
    for (model, warm), rs in rows.items():
        med = statistics.median
        print(
            f"{model}, {'warm (a later seed)' if warm else 'cold (a task first seen)'}: decision "
            f"{med(r.total_s for r in rs):.1f} s = plan {med(r.plan_s for r in rs):.1f} s "
            f"(prefill {med(r.plan_phases.prefill_s for r in rs):.1f} + decode "
            f"{med(r.plan_phases.decode_s for r in rs):.1f}) + ICL reply {med(r.llm_s for r in rs):.1f} s "
            f"(prefill {med(r.icl_phases.prefill_s for r in rs):.1f} + decode "
            f"{med(r.icl_phases.decode_s for r in rs):.1f}), over {len(rs)} decisions"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
