"""``dr import-rlbench``: import RLBench / AGNOSTOS demo folders into a library."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dr_core.config import DRConfig
from dr_core.decompose.importers.batch import import_rlbench
from dr_core.decompose.importers.rlbench import (
    CAMERAS,
    RLBenchImportConfig,
    load_object_names,
    save_to_library,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import-rlbench",
        help="import RLBench demo folders (low_dim_obs.pkl + camera images) into a library",
        description="Read RLBench episode folders without CoppeliaSim: pickles through a restricted "
        "unpickler, keyframes by the ARM/PerAct rule, 7-int actions with the RLBench codec, object "
        "positions from masks + depth. Bad episodes are reported and skipped.",
    )
    p.add_argument("path", type=Path, help="dataset root, task folder or episode folder")
    p.add_argument(
        "--out", type=Path, required=True, metavar="LIBRARY_DIR", help="library directory to write"
    )
    p.add_argument("--tasks", nargs="+", metavar="TASK", help="import only these tasks")
    p.add_argument(
        "--object-names",
        type=Path,
        metavar="JSON",
        help='mask id -> object name: {"83": "red_block"} or {"<task>": {"83": "red_block"}}',
    )
    p.add_argument(
        "--image-cameras",
        nargs="+",
        default=["front"],
        metavar="CAM",
        help=f"cameras whose RGB is kept per keyframe (RLBench: {', '.join(CAMERAS)}); default front",
    )
    p.add_argument(
        "--position-cameras",
        nargs="+",
        metavar="CAM",
        help="cameras used for object positions (default: all)",
    )
    p.add_argument("--dry-run", action="store_true", help="report what would be imported; write nothing")
    p.add_argument("--json", action="store_true", help="print the import report as JSON")
    DRConfig.add_cli_arguments(p)  # --config / --voxels / --bounds-min ... set the action codec
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    names = load_object_names(args.object_names) if args.object_names else None
    cfg = RLBenchImportConfig(
        image_cameras=tuple(args.image_cameras),
        position_cameras=tuple(args.position_cameras) if args.position_cameras else None,
        object_names=names,
        codec=DRConfig.from_cli(args).codec.make_codec(),
    )

    def progress(i: int, total: int, ref) -> None:
        if not args.json and sys.stderr.isatty():
            print(f"\r[{i + 1}/{total}] {ref.task} episode{ref.episode}", end="", file=sys.stderr)

    report = import_rlbench(args.path, cfg, tasks=args.tasks, progress=progress)
    target = None
    if report.demos and not args.dry_run:
        target = save_to_library(report.demos, args.out, cfg, source=args.path)
    if args.json:
        out = report.to_dict() | {"library": str(target) if target else None}
        print(json.dumps(out, indent=2))
    else:
        print(report.summary())
        if target:
            print(f"library: {target}")
    if not report.demos:
        return 1
    return 0 if report.ok else 1
