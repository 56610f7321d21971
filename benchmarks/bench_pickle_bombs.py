"""Small hostile pickles against the RLBench importer: refused or contained, with time and memory.

    python benchmarks/bench_pickle_bombs.py [--memory-mib 2048] [--seconds 120] [--only cpu]

For each payload of tests/security/payloads.py (each under 1 kB; unchecked they ask for
gigabytes, hang, or change the allow-list; CHILD_ONLY ones pass every per-object cap and
only the child's memory limit stops them), prints the in-process result of ``safe_loads``
(time, growth of this process's peak RSS) and the result of importing it as an episode's
``low_dim_obs.pkl`` through the import sandbox (time and the child's peak RSS).

CPU_BOMBS spin within every cap; only the time limit stops them, so each costs ``--seconds``
(each is imported twice: as a fresh child's first episode and as the episode after a kill).
They are never loaded in this process. ``--only cpu`` imports just them, and prints the
seconds each episode cost against the limit.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--memory-mib", type=int, default=2048)
    p.add_argument("--seconds", type=float, default=120.0)
    p.add_argument("--only", choices=("all", "cpu"), default="all", help="cpu: only the CPU bombs")
    args = p.parse_args()

    from dr_core.decompose.importers import RLBenchImportConfig, find_episodes
    from dr_core.decompose.importers.rlbench_pickle import safe_loads
    from dr_core.decompose.importers.sandbox import ImportSandbox, SandboxLimits
    from dr_core.exceptions import DRError
    from tests.rlbench_fixture import write_episode
    from tests.security.payloads import BOMBS, CHILD_ONLY, CPU_BOMBS

    def peak_mib() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    in_process = BOMBS if args.only == "all" else {}
    if in_process:
        print(f"{'payload':24s} {'bytes':>5s}  {'in-process':>10s} {'+RSS':>6s}  result")
    for name, (data, what) in in_process.items():
        before, t = peak_mib(), time.perf_counter()
        try:
            safe_loads(data)
            result = "loaded (harmless)"
        except DRError as e:
            result = f"{type(e).__name__}: {str(e)[:70]}"
        dt = time.perf_counter() - t
        print(
            f"{name:24s} {len(data):5d}  {dt * 1000:8.2f}ms {peak_mib() - before:5.0f}M  {result}  [{what}]"
        )

    root = Path(tempfile.mkdtemp(prefix="dr-bombs-"))
    everything = {**BOMBS, **CHILD_ONLY} if args.only == "all" else {}
    # Each CPU bomb twice in a row: a fresh child's first episode, then the one after its kill.
    cpu = [
        (f"{name} ({k})", data) for name, (data, _) in CPU_BOMBS.items() for k in ("first", "after a kill")
    ]
    payloads = [(name, data) for name, (data, _) in everything.items()] + cpu
    for i, (_, data) in enumerate(payloads):
        ep = root / "stack_blocks/all_variations/episodes" / f"episode{i}"
        write_episode(ep, episode=i, size=16)
        (ep / "low_dim_obs.pkl").write_bytes(data)
    limits = SandboxLimits(memory_bytes=args.memory_mib * 1024**2, seconds_per_episode=args.seconds)
    print(
        f"\nimport sandbox (spawned child, +{args.memory_mib} MiB of address space, {args.seconds:g} s each)"
    )
    print(f"{'payload':34s} {'wall':>8s} {'in child':>8s} {'child peak RSS':>15s}  result")
    names = [name for name, _ in payloads]
    cpu_walls = []
    with ImportSandbox(RLBenchImportConfig(), limits) as box:
        for ref in find_episodes(root):
            t = time.perf_counter()
            try:
                box.import_episode(ref)
                result = "imported"
            except DRError as e:
                result = f"refused: {str(e).split('.pkl: ')[-1][:140]}"
            dt = time.perf_counter() - t
            peak = box.last.peak_rss_bytes if box.last else None
            peak_txt = f"{peak / 1024**2:.0f} MiB" if peak else "-"
            inner = f"{box.last.seconds:7.3f}s" if box.last else "-"
            print(f"{names[ref.episode]:34s} {dt:7.3f}s {inner:>8s} {peak_txt:>15s}  {result}")
            if names[ref.episode] in dict(cpu):
                cpu_walls.append((dt, box.last.seconds if box.last else float("nan")))
    if cpu_walls:
        print(
            "\nCPU-bomb episodes (wall with a fresh child's start-up / the episode's own time): "
            + ", ".join(f"{w:.1f} / {e:.1f}" for w, e in cpu_walls)
            + f" s (the limit: {args.seconds:g} s per episode; {getattr(box, 'starts', '?')} children)"
        )
    print(f"\nthis process's peak RSS: {peak_mib():.0f} MiB")


if __name__ == "__main__":
    main()
