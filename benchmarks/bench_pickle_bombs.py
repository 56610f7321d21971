"""Small hostile pickles against the RLBench importer: refused or contained, with time and memory.

    python benchmarks/bench_pickle_bombs.py [--memory-mib 2048] [--seconds 120]

For each payload of tests/security/payloads.py (each under 1 kB; unchecked they ask for
gigabytes, hang, or change the allow-list; CHILD_ONLY ones pass every per-object cap and
only the child's memory limit stops them), prints the in-process result of ``safe_loads``
(time, growth of this process's peak RSS) and the result of importing it as an episode's
``low_dim_obs.pkl`` through the import sandbox (time and the child's peak RSS).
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
    args = p.parse_args()

    from dr_core.exceptions import DRError
    from dr_core.importers import RLBenchImportConfig, find_episodes
    from dr_core.importers.rlbench_pickle import safe_loads
    from dr_core.importers.sandbox import ImportSandbox, SandboxLimits
    from tests.rlbench_fixture import write_episode
    from tests.security.payloads import BOMBS, CHILD_ONLY

    def peak_mib() -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    print(f"{'payload':24s} {'bytes':>5s}  {'in-process':>10s} {'+RSS':>6s}  result")
    for name, (data, what) in BOMBS.items():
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
    everything = {**BOMBS, **CHILD_ONLY}
    for i, (data, _) in enumerate(everything.values()):
        ep = root / "stack_blocks/all_variations/episodes" / f"episode{i}"
        write_episode(ep, episode=i, size=16)
        (ep / "low_dim_obs.pkl").write_bytes(data)
    limits = SandboxLimits(memory_bytes=args.memory_mib * 1024**2, seconds_per_episode=args.seconds)
    print(
        f"\nimport sandbox (spawned child, +{args.memory_mib} MiB of address space, {args.seconds:g} s each)"
    )
    print(f"{'payload':24s} {'wall':>8s} {'in child':>8s} {'child peak RSS':>15s}  result")
    names = list(everything)
    with ImportSandbox(RLBenchImportConfig(), limits) as box:
        for ref in find_episodes(root):
            t = time.perf_counter()
            try:
                box.import_episode(ref)
                result = "imported"
            except DRError as e:
                result = f"refused: {str(e).split('.pkl: ')[-1][:90]}"
            dt = time.perf_counter() - t
            peak = box.last.peak_rss_bytes if box.last else None
            peak_txt = f"{peak / 1024**2:.0f} MiB" if peak else "-"
            inner = f"{box.last.seconds:7.3f}s" if box.last else "-"
            print(f"{names[ref.episode]:24s} {dt:7.3f}s {inner:>8s} {peak_txt:>15s}  {result}")
    print(f"\nthis process's peak RSS: {peak_mib():.0f} MiB")


if __name__ == "__main__":
    main()
