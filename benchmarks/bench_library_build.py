"""Library build time: ``dr build-library`` for the seen tasks into a temporary directory.

python benchmarks/bench_library_build.py                     # 2 episodes per seen task, shipped settings
python benchmarks/bench_library_build.py --episodes-per-task 1 --tasks close_jar,turn_tap

The shipped settings: front at 128x128 (phi_vis), all five cameras at 256x256 for display, WebP.
The load time of the shipped library (assets/library) is printed too.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from dr_core.data.store import load_library
from dr_core.decompose.build import build_library


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="seen")
    p.add_argument("--episodes-per-task", type=int, default=2)
    p.add_argument("--plain", action="store_true", help="front 128x128 PNG only (no display renders)")
    args = p.parse_args()
    shipped = dict(
        cameras=("front",),
        display_cameras=("front", "overhead", "left_shoulder", "right_shoulder", "wrist"),
        image_format="webp",
    )
    kw = {} if args.plain else shipped
    tmp = Path(tempfile.mkdtemp(prefix="dr-bench-lib-"))
    try:
        out = tmp / "lib"
        t = time.perf_counter()
        report = build_library(
            out, tasks=args.tasks, episodes_per_task=args.episodes_per_task, progress=False, **kw
        )
        build_s = time.perf_counter() - t
        t = time.perf_counter()
        report2 = build_library(
            out, tasks=args.tasks, episodes_per_task=args.episodes_per_task, progress=False, **kw
        )
        resume_s = time.perf_counter() - t
        t = time.perf_counter()
        lib = load_library(out)
        load_s = time.perf_counter() - t
        size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
        kfs = sum(len(d.keyframes) for d in lib)
        print(
            f"tasks={args.tasks} episodes/task={args.episodes_per_task}: {len(report.added)} demos, "
            f"{kfs} keyframes, {len(report.retries)} retried, {len(report.failed)} failed"
        )
        print(
            f"library build time: {build_s:.1f} s ({build_s / max(1, len(report.added)):.2f} s per demo, "
            f"{'128x128 front PNG' if args.plain else '128x128 front + 5 cameras at 256x256, WebP'}, "
            "ground-truth labels)"
        )
        print(f"resume with nothing to do: {resume_s:.2f} s (skipped {len(report2.skipped)})")
        print(f"load_library: {1000 * load_s:.0f} ms; size on disk {size / 1e6:.2f} MB")
        root = Path(__file__).resolve().parents[1] / "assets" / "library"
        if (root / "library.db").exists():
            t = time.perf_counter()
            shipped_lib = load_library(root)
            load_s = time.perf_counter() - t
            size = sum(f.stat().st_size for f in root.rglob("*") if f.is_file())
            print(
                f"shipped library: {len(shipped_lib)} demos, {size / 1e6:.1f} MB, "
                f"load_library {1000 * load_s:.0f} ms"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
