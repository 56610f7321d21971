"""Library load time: ``load_library`` and ``known_image_files`` on the shipped library.

python benchmarks/bench_library_load.py              # assets/library, best of 3
python benchmarks/bench_library_load.py --repeat 1 --library path/to/lib

Also times the full image-path check (``os.path.realpath`` of every stored path, what the
store did for each image before the per-folder listing check) on the same paths, so the
share of the load that the path check costs is visible in one run.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from dr_core.data.store import IMAGES_DIR, LibraryStore, load_library, shipped_library_path


def _best(fn, repeat: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--library", type=Path, default=shipped_library_path())
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args()

    load_s, lib = _best(lambda: load_library(args.library), args.repeat)
    kfs = sum(len(d.keyframes) for d in lib)  # type: ignore[attr-defined]
    with LibraryStore.open(args.library) as store:
        rows = [r[0] for r in store._conn.execute("SELECT path FROM images")]
        known_s, known = _best(store.known_image_files, args.repeat)
        check_s, _ = _best(lambda: store._images_inside(rows), args.repeat)
        images = os.path.realpath(store.root / IMAGES_DIR) + os.sep
        full_s, _ = _best(
            lambda: [t for r in rows if (t := os.path.realpath(store.root / r)).startswith(images)],
            args.repeat,
        )
    print(f"library {args.library}: {len(lib)} demos, {kfs} keyframes, {len(rows)} image paths")  # type: ignore[arg-type]
    print(f"load_library: {1000 * load_s:.0f} ms (best of {args.repeat})")
    print(f"known_image_files: {1000 * known_s:.0f} ms for {len(known)} files")  # type: ignore[arg-type]
    print(
        f"image-path check of every stored path: {1000 * check_s:.0f} ms (listing check) vs "
        f"{1000 * full_s:.0f} ms (realpath of each path)"
    )


if __name__ == "__main__":
    main()
