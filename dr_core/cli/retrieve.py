"""``dr retrieve``: run dual-library retrieval for a plan and print the chosen demos."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dr_core.config import DRConfig
from dr_core.data.records import Demo
from dr_core.decompose.skills import parse_plan
from dr_core.exceptions import LibraryError, RetrievalError
from dr_core.retrieve import DualLibraryRetriever, RetrievalResult


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "retrieve",
        help="rank a library's demos for a predicted plan (dynamic + coverage-aware libraries)",
        description="Choose the in-context demos for a plan S_hat: the top k_sim by fused visual "
        "and plan similarity, then up to k_cov coverage picks that fill the plan's missing skill tokens.",
    )
    p.add_argument("--library", type=Path, required=True, help="library directory or .json file")
    plan = p.add_mutually_exclusive_group(required=True)
    plan.add_argument("--plan", help='predicted skills, e.g. "Reach[red_block], Grasp[red_block], ..."')
    plan.add_argument("--plan-from-demo", metavar="ID", help="use this demo's own skill labels as the plan")
    p.add_argument("--features", type=Path, help=".npy (N, D) global image features in library order")
    p.add_argument(
        "--encoder",
        default="efficientnet-lite0",
        help="for --query-demo on a library directory without --features: the visual encoder "
        "(efficientnet-lite0, dinov3[:PATH], ..., none); features are cached in the library",
    )
    p.add_argument(
        "--query-demo",
        metavar="ID",
        help="use this demo's feature as the visual query and leave the demo out of the pool",
    )
    p.add_argument("--exclude", nargs="*", default=[], metavar="ID", help="demo ids to leave out")
    p.add_argument("--pin", nargs="*", default=[], metavar="ID", help="demo ids to force into D_dyn")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    DRConfig.add_cli_arguments(p)
    p.set_defaults(func=run)


def load_demos(path: Path) -> list[Demo]:
    """Demos of a library directory (SQLite store) or a .json library file."""
    if path.is_dir():
        try:
            from dr_core.data.store import load_library
        except ImportError as e:  # pragma: no cover - the store ships with dr_core
            raise LibraryError(f"cannot read library directory {path}: {e}") from None
        return list(load_library(path).demos)
    if path.suffix == ".json":
        from dr_core.data.library_json import load_library_json

        return list(load_library_json(path).demos)
    raise LibraryError(f"{path} is neither a library directory nor a .json library file")


def _demo_by_id(demos: list[Demo], demo_id: str) -> int:
    for i, d in enumerate(demos):
        if d.id == demo_id:
            return i
    sample = ", ".join(d.id for d in demos[:5])
    raise RetrievalError(f"no demo with id {demo_id!r} in the library; ids look like: {sample}, ...")


def run(args: argparse.Namespace) -> int:
    cfg = DRConfig.from_cli(args)
    demos = load_demos(args.library)
    if not demos:
        raise LibraryError(f"library {args.library} has no demos")
    if args.plan is not None:
        plan = parse_plan(args.plan)
    else:
        plan = [s for s in demos[_demo_by_id(demos, args.plan_from_demo)].skills if s is not None]
    features = None
    if args.features is not None:
        try:
            features = np.load(args.features)
        except (OSError, ValueError) as e:
            raise LibraryError(f"cannot read features {args.features}: {e}") from None
    if features is None and args.query_demo is not None and args.library.is_dir() and args.encoder != "none":
        from dr_core.run_config import RunConfig
        from dr_core.workspace import Workspace

        ws = Workspace(args.library, RunConfig(encoder=args.encoder).with_dr_config(cfg))
        try:
            features = ws.features()
        finally:
            ws.close()
    query = None
    exclude = list(args.exclude)
    if args.query_demo is not None:
        qi = _demo_by_id(demos, args.query_demo)
        exclude.append(args.query_demo)
        if features is not None:
            if len(features) != len(demos):
                raise RetrievalError(
                    f"{args.features} has {len(features)} rows but the library has {len(demos)} demos"
                )
            query = features[qi]
    retriever = DualLibraryRetriever.from_demos(demos, features, cfg.retrieval)
    result = retriever.retrieve(plan, query, exclude=exclude, pin=args.pin)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(format_result(result, demos, retriever))
    return 0


def format_result(result: RetrievalResult, demos: list[Demo], retriever: DualLibraryRetriever) -> str:
    lines = [f"plan: {', '.join(result.plan)}", ""]
    lines.append(
        f"{'#':>3}  {'library':<9} {'demo':<28} {'task':<26} {'visual':>7} {'plan':>6} {'fused':>6}  note"
    )
    for d in result.demos:
        vis = "-" if d.visual is None else f"{d.visual_norm:.3f}"
        note = "pinned" if d.pinned else ""
        if d.library == "coverage":
            note = f"Score {d.coverage_score:.3f}, fills {', '.join(d.new_tokens)}"
        lines.append(
            f"{d.rank:>3}  {d.library:<9} {d.demo_id[:28]:<28} {demos[d.index].task[:26]:<26} "
            f"{vis:>7} {d.plan:6.3f} {d.fused:6.3f}  {note}"
        )
    lines += [
        "",
        f"plan tokens: {', '.join(result.plan_tokens) or '(none)'}",
        f"gap after the dynamic library: {', '.join(result.gap_before) or '(none)'}",
        f"gap after the coverage library: {', '.join(result.gap_after) or '(none)'}",
        "gap tokens in no library demo (no pick can fill them): "
        + (", ".join(retriever.tokens_in_no_demo(result.gap_before)) or "(none)"),
    ]
    return "\n".join(lines)
