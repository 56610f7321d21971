"""``dr build-library``: expert demos of the embedded MuJoCo suite into a library directory
(:func:`dr_core.decompose.build.build_library`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dr_core.decompose.build import build_library


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size is WIDTHxHEIGHT, e.g. 128x128, got {text!r}") from None
    return w, h


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "build-library",
        help="record expert demos of the MuJoCo suite into a library",
        description="Run the scripted experts of the embedded MuJoCo suite, pick keyframes, label "
        "segments with the ground-truth annotator and store the demos. Resumable: rerun the same "
        "command after an interruption.",
    )
    p.add_argument(
        "--tasks",
        default="seen",
        help="seen (default), unseen, unseen_l1, unseen_l2, unseen_l3, all, or comma-separated task names",
    )
    p.add_argument("--episodes-per-task", type=int, default=5, help="demos per task (default 5)")
    p.add_argument("--out", required=True, type=Path, help="library directory (created if missing)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed (default 0)")
    p.add_argument(
        "--cameras",
        default="front",
        help="comma-separated cameras stored at --image-size; the first feeds phi_vis "
        "(front, overhead, left_shoulder, right_shoulder, wrist)",
    )
    p.add_argument(
        "--image-size", type=_size, default=(128, 128), help="WIDTHxHEIGHT of stored images (default 128x128)"
    )
    p.add_argument(
        "--display-cameras",
        default="",
        help="comma-separated cameras also stored at --display-size for the dashboard (default none)",
    )
    p.add_argument(
        "--display-size",
        type=_size,
        default=(256, 256),
        help="WIDTHxHEIGHT of display renders (default 256x256)",
    )
    p.add_argument("--image-format", default="png", help="png (default, lossless), webp or jpeg")
    p.add_argument("--no-annotate", action="store_true", help="store demos without skill labels")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cams = tuple(c.strip() for c in args.cameras.split(",") if c.strip())
    display = tuple(c.strip() for c in args.display_cameras.split(",") if c.strip())
    report = build_library(
        args.out,
        tasks=args.tasks,
        episodes_per_task=args.episodes_per_task,
        seed=args.seed,
        cameras=cams,
        image_size=args.image_size,
        annotate=not args.no_annotate,
        progress=not args.no_progress,
        display_cameras=display,
        display_size=args.display_size,
        image_format=args.image_format,
    )
    print(
        f"{report.out}: added {len(report.added)}, already present {len(report.skipped)}, "
        f"failed {len(report.failed)} ({report.seconds:.1f} s)"
    )
    for demo_id, why in report.failed.items():
        print(f"  failed {demo_id}: {why}", file=sys.stderr)
    return 1 if report.failed else 0
