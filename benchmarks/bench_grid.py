"""The component grid of the README's action figures, on a fixed slice of its tasks: wall time,
seconds and decisions per episode by row, and the table, compared with a reference run.

    python benchmarks/bench_grid.py                               # 2 tasks x 5 rows x 3 seeds
    python benchmarks/bench_grid.py --keep runs/grid-slice-before # keep the run as a reference
    python benchmarks/bench_grid.py --reference runs/grid-slice-before

Runs ``dr eval --grid components --seeds 3 --episodes 1 --max-steps 15 --no-oracle-row
--workers 2`` (the README's full-grid command) with ``--tasks`` cut to the slice, live, on a
private copy of the shipped library. Prints the run's wall time and its scale to the 26 unseen
tasks, and per row: episodes, mean seconds per episode, decisions per episode, successes.

``--reference RUN`` replays RUN's recorded replies with this code (``--record-mode replay``)
and compares its episodes one by one (outcome, steps and a digest of the actions) with RUN's
own: a change that keeps the method's requests and replies leaves every episode the same.
``--reference`` also runs this code live (the timing) unless ``--replay-only``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# One L1 and one L2 unseen task, fixed: the slice's minutes are compared across commits.
SLICE = "put_rubbish_in_bin,take_lid_off_saucepan"
UNSEEN_TASKS = 26
GRID_FLAGS = [
    "--grid", "components", "--seeds", "3", "--episodes", "1", "--max-steps", "15",
    "--no-oracle-row", "--workers", "2", "--no-progress", "--no-figures",
]  # fmt: skip


def run_grid(library: Path, tasks: str, out: Path, *extra: str) -> float:
    """``dr eval`` of the slice into ``out``; its wall seconds."""
    cmd = [sys.executable, "-m", "dr_core", "eval", "--library", str(library), "--tasks", tasks]
    cmd += [*GRID_FLAGS, "--out", str(out), *extra]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    return time.perf_counter() - t


def episodes(run: Path) -> dict[tuple, dict]:
    """Per (method, task, episode, seed): what an episode's result is made of."""
    from dr_core.evaluation import RunStore

    with RunStore.open(run) as store:
        digests = {
            (m["method"], m["task"], m["episode"], m["seed"]): m.get("actions_digest", "")
            for m in store.metrics()
        }
        out = {}
        for r in store.rows(with_trace=True):
            decisions = len(r.trace.get("decisions", [])) if r.trace else 0
            out[r.key] = {
                "success": r.success,
                "outcome": r.outcome,
                "steps": r.steps,
                "actions": digests.get(r.key, ""),
                "wall_s": r.wall_s,
                "decisions": decisions,
            }
        return out


def print_rows(eps: dict[tuple, dict]) -> None:
    by_method: dict[str, list[dict]] = defaultdict(list)
    for key, e in eps.items():
        by_method[key[0]].append(e)
    print("row | episodes | s per episode | decisions per episode | successes")
    for method, es in by_method.items():
        print(
            f"{method} | {len(es)} | {statistics.mean(e['wall_s'] for e in es):.1f} | "
            f"{statistics.mean(e['decisions'] for e in es):.1f} | {sum(e['success'] for e in es)}"
        )


def llm_cost(run: Path) -> None:
    """Per row and model (the acting one, the planner's), from the run's recorded replies: the
    requests the model answered (a memo hit is not one), their prompt tokens (of them, cached),
    and their seconds (of them, prefill)."""
    import json

    print("row | model | requests | prompt tokens (cached) | LLM s (prefill s)")
    for row_dir in sorted(p for p in (run / "llm").iterdir() if p.is_dir()):
        for role, pattern in (("acting", "*-s[0-9]*.jsonl"), ("planner", "*.planner.jsonl")):
            n = tokens = cached = 0
            seconds = prefill = 0.0
            for f in sorted(row_dir.rglob(pattern)):
                if role == "acting" and f.name.endswith(".planner.jsonl"):
                    continue
                for line in f.read_text().splitlines():
                    c = json.loads(line).get("completion") or {}
                    if c.get("replayed"):
                        continue
                    n += 1
                    tokens += c.get("prompt_tokens") or 0
                    cached += c.get("cached_prefix_tokens") or 0
                    seconds += c.get("latency_s") or 0.0
                    prefill += c.get("prefill_s") or 0.0
            if n:
                print(f"{row_dir.name} | {role} | {n} | {tokens} ({cached}) | {seconds:.0f} ({prefill:.0f})")


def compare(reference: dict[tuple, dict], replayed: dict[tuple, dict]) -> int:
    """Print the episodes whose result differs; their count."""
    fields = ("success", "outcome", "steps", "actions")
    differ = 0
    for key in sorted(set(reference) | set(replayed)):
        a, b = reference.get(key), replayed.get(key)
        if a is None or b is None or any(a[f] != b[f] for f in fields):
            differ += 1
            show = lambda e: None if e is None else {f: e[f] for f in fields}  # noqa: E731
            print(f"  differs: {key}: reference {show(a)}, now {show(b)}")
    return differ


def main() -> int:
    from dr_core.data.paths import SHIPPED_LIBRARY, copy_library

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=SLICE, help=f"the slice (default {SLICE})")
    ap.add_argument("--keep", type=Path, help="write the live run here (a later --reference)")
    ap.add_argument("--reference", type=Path, help="a run of this bench to replay and compare with")
    ap.add_argument("--replay-only", action="store_true", help="with --reference: skip the live run")
    args = ap.parse_args()
    if args.reference is not None and not (args.reference / "run.db").is_file():
        ap.error(
            f"--reference {args.reference} is not a run of this bench (no run.db); make one with --keep DIR"
        )
    if args.replay_only and args.reference is None:
        ap.error("--replay-only replays a --reference run; give one")
    if args.keep is not None and args.keep.exists():
        ap.error(f"--keep {args.keep} exists; give a new folder")
    tmp = Path(tempfile.mkdtemp(prefix="bench-grid-"))
    try:
        library = copy_library(SHIPPED_LIBRARY, tmp / "library")
        n_tasks = len([t for t in args.tasks.split(",") if t.strip()])
        if not args.replay_only:
            live = args.keep or tmp / "live"
            wall = run_grid(library, args.tasks, live)
            print(f"\nlive: {args.tasks}: {wall:.0f} s wall on {os.cpu_count()} cores")
            print(f"scaled to the {UNSEEN_TASKS} unseen tasks: {wall * UNSEEN_TASKS / n_tasks / 60:.0f} min")
            print_rows(episodes(live))
            llm_cost(live)
        if args.reference is not None:
            replay = tmp / "replay"
            shutil.copytree(args.reference / "llm", replay / "llm")  # the recorded replies
            wall = run_grid(library, args.tasks, replay, "--record-mode", "replay")
            ref, now = episodes(args.reference), episodes(replay)
            print(f"\nreplay of {args.reference}'s replies with this code: {wall:.0f} s")
            differ = compare(ref, now)
            print(f"episodes that differ from the reference: {differ} of {len(ref)}")
            return 1 if differ else 0
        return 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
