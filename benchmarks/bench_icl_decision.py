"""One ICL decision of the embedded model, as the dashboard and ``dr eval`` make it: the plan,
the dual-library retrieval, the prompt and the LLM reply, timed per phase, tuned vs untuned.

    python benchmarks/bench_icl_decision.py                       # 4 unseen tasks, ~3 minutes
    python benchmarks/bench_icl_decision.py --tasks close_fridge,phone_on_base --models tuned
    python benchmarks/bench_icl_decision.py --decoder token    # llama-cpp-python's own loop

Prints per decision: the model, task, demos and prompt tokens, the seconds of each phase, and
whether the reply parsed; then the median LLM and total seconds per model. The first decision
of a model includes loading it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dr_core.data.paths import shipped_library_path  # noqa: E402
from dr_core.llm.llama_cpp_local import FAST_GREEDY_ENV  # noqa: E402
from dr_core.methods import METHODS, build_planner, build_predictor, method_view  # noqa: E402
from dr_core.predictors import PredictorQuery  # noqa: E402
from dr_core.workspace import BackendConfig, Workspace  # noqa: E402

TASKS = "put_rubbish_in_bin,close_fridge,phone_on_base,take_lid_off_saucepan"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=TASKS)
    ap.add_argument(
        "--models", default="tuned,untuned", help="embedded models: tuned, untuned, or a run folder"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--decoder",
        choices=("batched", "token"),
        default="batched",
        help="greedy decoding several tokens per pass (the default) or a token at a time",
    )
    args = ap.parse_args()
    # Read by every llama.cpp client, the planner's worker process included (it inherits it).
    os.environ[FAST_GREEDY_ENV] = "1" if args.decoder == "batched" else "0"
    print(f"decoder: {args.decoder}")
    totals: dict[str, list[tuple[float, float]]] = {}
    print("model | task | demos | prompt tokens | plan s | retrieval s | llm s | total s | parsed")
    for model in [m.strip() for m in args.models.split(",") if m.strip()]:
        # A workspace (and so a planner process) per model: the second model must not find the
        # first one's plan prompts warm in the planner's prefix cache.
        ws = Workspace(shipped_library_path(), backends=BackendConfig(planner="llm"))
        try:
            method = replace(METHODS["sa-icl"], llm={"backend": "embedded", "model": model})
            view = method_view(method, ws)
            for task in [t.strip() for t in args.tasks.split(",") if t.strip()]:
                env = view.make_env(task)
                try:
                    descriptions, obs = env.reset(seed=args.seed)
                    planner = build_planner(method, view, task=task, seed=args.seed)
                    predictor = build_predictor(method, view, planner)
                    t = time.perf_counter()
                    d = predictor.predict(PredictorQuery(instruction=descriptions[0], observation=obs))
                    total = time.perf_counter() - t
                finally:
                    env.close()
                tr = d.trace
                s = tr.timings_s
                totals.setdefault(model, []).append((s.get("llm", float("nan")), total))
                print(
                    f"{model} | {task} | {tr.demos_in_prompt} | {tr.tokens.get('prompt', 0)} | "
                    f"{s.get('plan', 0):.1f} | {s.get('retrieval', 0):.2f} | {s.get('llm', 0):.1f} | "
                    f"{total:.1f} | {'yes' if d.ok else 'no: ' + (tr.error or d.failure)}"
                )
        finally:
            ws.close()
    for model, rows in totals.items():
        llm = statistics.median(r[0] for r in rows)
        total = statistics.median(r[1] for r in rows)
        print(f"{model}: median LLM {llm:.1f} s, median decision {total:.1f} s over {len(rows)} decisions")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
