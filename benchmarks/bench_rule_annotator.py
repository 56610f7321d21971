"""Segment-label accuracy of the rule annotator on the suite's seen-task demos, with the
simulator state hidden, against the ground-truth annotator's labels.

    python benchmarks/bench_rule_annotator.py                      # the shipped library
    python benchmarks/bench_rule_annotator.py --library DIR --per-task

Each demo keeps what a real recording has: the keyframes' gripper poses and states and the
instruction. Its object positions are removed, and its labels too. The rule annotator then
proposes labels, the core's rules clean them, and each segment is scored against the
library's stored label (the ground-truth annotator's, from the simulator state):

- exact: verb and objects both equal;
- verb: the verb alone equal.

Two settings: ``instruction only`` (object names come from the instruction's noun phrases),
and ``with object names`` (the task's object and movable-object names from the library's
task metadata; still no positions).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

from dr_core.data.store import load_library, shipped_library_path
from dr_core.decompose.annotation.rules import RuleAnnotator


def _hidden(demo):
    """The demo as a recording without simulator state: no object positions, no labels."""
    kfs = tuple(replace(k, scene={}, label=None) for k in demo.keyframes)
    return replace(demo, keyframes=kfs)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--library", type=Path, default=shipped_library_path())
    p.add_argument("--per-task", action="store_true", help="print each task's exact-label accuracy")
    args = p.parse_args()
    print("$ " + shlex.join(["python", "benchmarks/bench_rule_annotator.py", *sys.argv[1:]]))
    lib = load_library(args.library)
    demos = [d for d in lib.demos if d.is_labelled and lib.metadata.tasks[d.task].split == "seen"]
    tasks = sorted({d.task for d in demos})
    segments = sum(d.num_segments for d in demos)
    print(f"{len(demos)} labelled seen-task demos of {len(tasks)} tasks, {segments} segments")
    rows = []
    for setting in ("instruction only", "with object names"):
        exact = verb = total = 0
        per_task: dict[str, list[int]] = defaultdict(lambda: [0, 0])
        for d in demos:
            meta = lib.metadata.tasks[d.task]
            annotator = (
                RuleAnnotator()
                if setting == "instruction only"
                else RuleAnnotator(objects=meta.objects, movable=meta.movable_objects)
            )
            movable = meta.movable_objects if setting != "instruction only" else ()
            got = annotator.annotate(_hidden(d), movable).demo.skills
            for want, have in zip(d.skills, got, strict=True):
                total += 1
                ok = want == have
                exact += ok
                verb += want.verb == have.verb
                per_task[d.task][0] += ok
                per_task[d.task][1] += 1
        rows.append((setting, exact, verb, total))
        if args.per_task:
            print(f"\n{setting}: exact labels per task")
            for t in tasks:
                k, n = per_task[t]
                print(f"  {t:34s} {100 * k / n:5.1f}%  ({k}/{n})")
    print(f"\n{'setting':20s} {'exact':>8s} {'verb':>8s} {'segments':>9s}")
    for setting, exact, verb, total in rows:
        print(f"{setting:20s} {100 * exact / total:7.1f}% {100 * verb / total:7.1f}% {total:9d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
