"""Dual-library retrieval throughput on synthetic libraries of 1k, 10k and 100k demos.

    python benchmarks/bench_retrieval.py [--sizes 1000 10000 100000] [--dim 768] [--repeats 20]

Prints, per library size: index build time, retrieval latency (median and p95 of full
``DualLibraryRetriever.retrieve`` calls: visual cosine + min-max, plan Jaccards, fusion, top-k,
coverage greedy) and throughput in demos scored per second.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from dr_core.config import RetrievalConfig
from dr_core.retrieve import DualLibraryRetriever

# Skill templates in the style of the seen tasks; objects vary, verbs make the structure.
TEMPLATES = [
    ["Reach[{a}]", "Grasp[{a}]", "Lift[{a}]", "Place[{a}, {b}]", "Release[{a}]"],
    ["Reach[{a}]", "Grasp[{a}]", "Pull[{a}]", "Release[{a}]"],
    ["Reach[{a}]", "Press[{a}]"],
    ["Reach[{a}]", "Grasp[{a}]", "Lift[{a}]", "Stack[{a}, {b}]", "Release[{a}]"],
    ["Reach[{a}]", "Push[{a}, {b}]"],
    ["Reach[{a}]", "Grasp[{a}]", "Rotate[{a}]", "Release[{a}]"],
    ["Reach[{a}]", "Grasp[{a}]", "Lift[{a}]", "Insert[{a}, {b}]", "Release[{a}]"],
    ["Reach[{a}]", "Slide[{a}, {b}]"],
    ["Reach[{a}]", "Grasp[{a}]", "Move[{a}, {b}]", "Pour[{a}, {b}]", "Release[{a}]"],
    ["Reach[{a}]", "Open[{a}]", "Reach[{b}]", "Grasp[{b}]", "Place[{b}, {a}]", "Release[{b}]"],
]
RARE = ["Reach[{a}]", "Turn[{a}]"]  # 1% of demos: what the coverage-aware library has to find
OBJECTS = ["red_block", "blue_block", "cup", "plate", "bin", "drawer", "lid", "button", "peg", "target"]


def synthetic_library(n: int, dim: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    skills = []
    for _ in range(n):
        t = RARE if rng.random() < 0.01 else TEMPLATES[rng.integers(len(TEMPLATES))]
        a, b = rng.choice(OBJECTS, size=2, replace=False)
        seq = [s.format(a=a, b=b) for s in t]
        if rng.random() < 0.3:  # some demos chain two templates
            t2 = TEMPLATES[rng.integers(len(TEMPLATES))]
            seq += [s.format(a=b, b=a) for s in t2]
        skills.append(seq)
    features = rng.normal(size=(n, dim)).astype(np.float32)
    return skills, features


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    ap.add_argument("--dim", type=int, default=768, help="feature size (DINOv3 ViT-B: 768)")
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()

    plan = [
        "Reach[drawer]",
        "Open[drawer]",
        "Reach[red_block]",
        "Grasp[red_block]",
        "Place[red_block, drawer]",
        "Release[red_block]",
        "Reach[button]",
        "Press[button]",
        "Reach[tap]",
        "Turn[tap]",
    ]
    print(f"{'demos':>8} {'build s':>8} {'median ms':>10} {'p95 ms':>8} {'demos/s':>12}  picks")
    for n in args.sizes:
        skills, features = synthetic_library(n, args.dim)
        t0 = time.perf_counter()
        retriever = DualLibraryRetriever(skills, features, config=RetrievalConfig())
        build = time.perf_counter() - t0
        rng = np.random.default_rng(1)
        times = []
        for _ in range(args.repeats):
            q = rng.normal(size=args.dim).astype(np.float32)
            t0 = time.perf_counter()
            res = retriever.retrieve(plan, q)
            times.append(time.perf_counter() - t0)
        med, p95 = np.median(times), np.percentile(times, 95)
        print(
            f"{n:>8} {build:>8.2f} {med * 1e3:>10.1f} {p95 * 1e3:>8.1f} {n / med:>12,.0f}  "
            f"{len(res.dynamic)} dyn + {len(res.coverage)} cov, gap after {len(res.gap_after)}"
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {peak:.0f} MiB (features {args.dim}-d float32)")


if __name__ == "__main__":
    main()
