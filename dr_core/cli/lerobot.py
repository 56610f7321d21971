"""``dr import-lerobot`` and ``dr export-lerobot``: LeRobot datasets into skill libraries and
back, read and written by lerobot's own classes in ``.venv-lerobot`` (or ``--lerobot-python``);
``dr export-rerun``: a demo as a Rerun recording, written with the rerun-sdk lerobot brings."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dr_core.actions import ActionCodec
from dr_core.data.lerobot import export_lerobot, export_rerun
from dr_core.decompose.annotation.vlm import make_vlm
from dr_core.decompose.importers.lerobot import (
    LABEL_MODES,
    LeRobotImportConfig,
    import_lerobot,
    load_object_positions,
)

_PYTHON_HELP = "python with lerobot 0.4.4 (default: $DR_LEROBOT_PYTHON, this one, or .venv-lerobot)"


def _progress(quiet: bool):
    def show(i: int, total: int, what: str) -> None:
        if not quiet and sys.stderr.isatty():
            print(f"\r[{i + 1}/{total}] {what}   ", end="", file=sys.stderr)

    return show


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import-lerobot",
        help="import a LeRobot dataset (format v3.0 or v2.1) into a new skill library",
        description="Read a LeRobot dataset folder with lerobot's own LeRobotDataset, offline: keyframes "
        "from the gripper channel and the state's motion by the paper's rule (or the dataset's own "
        "subtask segmentation), images decoded at the keyframes, labels from the dataset's subtasks "
        "or proposed by the rule annotator for review. A failed import writes nothing.",
    )
    p.add_argument("root", type=Path, help="the dataset's root folder (it holds meta/info.json)")
    p.add_argument("--out", type=Path, required=True, metavar="LIBRARY_DIR", help="new library folder")
    p.add_argument("--state-key", help="the state feature (default observation.state)")
    p.add_argument(
        "--gripper-key", help="gripper feature, or KEY[INDEX] / KEY:NAME (default: a 'gripper' name)"
    )
    p.add_argument("--image-key", nargs="+", dest="image_keys", metavar="KEY", help="camera features to keep")
    p.add_argument("--gripper-closed-below", type=float, help="gripper values below this are closed")
    p.add_argument(
        "--objects",
        type=Path,
        metavar="JSON",
        help='object positions: {"<episode>"|"*": {"name": [x, y, z]}}',
    )
    p.add_argument(
        "--labels",
        choices=LABEL_MODES,
        default="auto",
        help="auto: the dataset's subtasks, else rules; vlm: proposed by --vlm",
    )
    p.add_argument(
        "--vlm",
        metavar="SPEC",
        help="the labelling VLM for --labels vlm: transformers-vlm:<local folder> or openai:<model>",
    )
    p.add_argument("--vlm-base-url", metavar="URL", help="the endpoint of --vlm openai:<model>")
    p.add_argument("--episodes", type=int, nargs="+", metavar="N", help="import only these episodes")
    p.add_argument(
        "--allow-no-gripper-change", action="store_true", help="accept episodes whose gripper never moves"
    )
    p.add_argument("--skip-bad", action="store_true", help="import the good episodes and list the bad ones")
    p.add_argument("--bounds-min", type=float, nargs=3, metavar=("X", "Y", "Z"), help="action codec box (m)")
    p.add_argument("--bounds-max", type=float, nargs=3, metavar=("X", "Y", "Z"))
    p.add_argument("--voxels", type=int, default=100)
    p.add_argument("--rot-step-deg", type=float, default=5.0)
    p.add_argument("--lerobot-python", help=_PYTHON_HELP)
    p.add_argument("--dry-run", action="store_true", help="read and report; write nothing")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run_import)

    e = sub.add_parser(
        "export-lerobot",
        help="write a skill library as a LeRobot dataset (format v3.0), labels as subtasks",
        description="One episode per demo and one frame per keyframe, written by lerobot's own writer: "
        "state, action (and its 7 ints), camera videos, and the skill labels as lerobot subtask "
        "annotations (subtask_index + meta/subtasks.parquet). dr import-lerobot reads it back exactly.",
    )
    e.add_argument("library", type=Path, help="the library folder")
    e.add_argument("--out", type=Path, required=True, metavar="DATASET_DIR", help="new dataset folder")
    e.add_argument("--repo-id", help="the dataset's repo id (default local/<out name>)")
    e.add_argument("--fps", type=int, default=10, help="frame rate written in info.json (default 10)")
    e.add_argument("--cameras", nargs="+", metavar="CAM", help="cameras to write (default: the library's)")
    e.add_argument("--limit", type=int, metavar="N", help="export only the first N demos")
    e.add_argument("--lerobot-python", help=_PYTHON_HELP)
    e.add_argument("--json", action="store_true", help="print the report as JSON")
    e.set_defaults(func=run_export)
    r = sub.add_parser(
        "export-rerun",
        help="write a demo as a Rerun recording (.rrd)",
        description="Write one demo of a library as a Rerun recording: the gripper pose and state, "
        "the action and skill label at each keyframe, the camera images, the object positions and "
        "the keyframe path. Needs lerobot's env (rerun-sdk comes with lerobot).",
    )
    r.add_argument("library", type=Path, help="the library folder")
    r.add_argument("--demo", required=True, metavar="ID", help="the demo's id (dr retrieve lists them)")
    r.add_argument("--out", type=Path, required=True, metavar="FILE.rrd", help="new recording file")
    r.add_argument("--lerobot-python", help=_PYTHON_HELP)
    r.set_defaults(func=run_rerun)


def run_import(args: argparse.Namespace) -> int:
    codec = None
    if args.bounds_min or args.bounds_max:
        if not (args.bounds_min and args.bounds_max):
            print("dr import-lerobot: error: give both --bounds-min and --bounds-max", file=sys.stderr)
            return 2
        codec = ActionCodec(args.bounds_min, args.bounds_max, args.voxels, args.rot_step_deg)
    if args.vlm and args.labels != "vlm":
        print("dr import-lerobot: error: --vlm proposes labels only with --labels vlm", file=sys.stderr)
        return 2
    cfg = LeRobotImportConfig(
        state_key=args.state_key,
        gripper_key=args.gripper_key,
        image_keys=tuple(args.image_keys) if args.image_keys else None,
        gripper_closed_below=args.gripper_closed_below,
        objects=load_object_positions(args.objects) if args.objects else None,
        codec=codec,
        labels=args.labels,
        vlm=make_vlm(args.vlm, args.vlm_base_url) if args.vlm else None,
        episodes=tuple(args.episodes) if args.episodes else None,
        allow_no_gripper_change=args.allow_no_gripper_change,
        python=args.lerobot_python,
    )
    report = import_lerobot(
        args.root, args.out, cfg, skip_bad=args.skip_bad, progress=_progress(args.json), dry_run=args.dry_run
    )
    if not args.json and sys.stderr.isatty():
        print(file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                {
                    "library": str(report.library) if report.library else None,
                    "demos": [d.id for d in report.demos],
                    "problems": list(report.problems),
                    "notes": list(report.notes),
                    "labels": report.label_source,
                },
                indent=2,
            )
        )
    else:
        print(report.summary())
    return 0 if report.demos and (report.ok or args.skip_bad) else 1


def run_export(args: argparse.Namespace) -> int:
    report = export_lerobot(
        args.library,
        args.out,
        repo_id=args.repo_id,
        fps=args.fps,
        cameras=tuple(args.cameras) if args.cameras else None,
        limit=args.limit,
        python=args.lerobot_python,
        progress=_progress(args.json),
    )
    if not args.json and sys.stderr.isatty():
        print(file=sys.stderr)
    if args.json:
        print(
            json.dumps({"dataset": str(report.dataset), "episodes": report.episodes, "frames": report.frames})
        )
    else:
        print(report.summary())
    return 0


def run_rerun(args: argparse.Namespace) -> int:
    print(export_rerun(args.library, args.demo, args.out, python=args.lerobot_python).summary())
    return 0
