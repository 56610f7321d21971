"""Imports and exports from the dashboard: the same code as `dr import-rlbench`,
`dr import-lerobot` and `dr export-lerobot`."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from dr_core.exceptions import DRError


def import_rlbench_folder(source: str, out_dir: str, tasks: str = "") -> tuple[str, dict[str, Any]]:
    """Import every episode under ``source`` into the library at ``out_dir`` (created if
    missing); returns (summary text, report). Bad episodes are reported, the rest import."""
    from dr_core.decompose.importers import RLBenchImportConfig, import_rlbench, save_to_library

    src, out = Path(source.strip()).expanduser(), Path(out_dir.strip()).expanduser()
    if not source.strip() or not src.is_dir():
        raise DRError(f"RLBench folder not found: {src}; give the folder holding <task>/... episode folders")
    if not out_dir.strip():
        raise DRError("give the folder of the library to write (a new or an existing RLBench library)")
    task_list = [t.strip() for t in tasks.replace(",", " ").split() if t.strip()] or None
    config = RLBenchImportConfig()
    report = import_rlbench(src, config, tasks=task_list)
    if report.demos:
        save_to_library(report.demos, out, config, source=src)
    summary = report.summary()
    if report.demos:
        summary += f"\n\nwritten to {out}; open it with: python3 app.py --library {out}"
    return summary, report.to_dict()


def import_lerobot_folder(
    source: str,
    out_dir: str,
    labels: str = "auto",
    vlm: Any = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> str:
    """``dr import-lerobot`` from the dashboard: the dataset at ``source`` into a new library at
    ``out_dir``; returns the report. A failed import writes nothing and says why. ``vlm`` (an
    LLM client that takes images) proposes the labels when ``labels`` is ``vlm``."""
    from dr_core.decompose.importers.lerobot import LeRobotImportConfig, import_lerobot

    src, out = Path(source.strip()).expanduser(), Path(out_dir.strip()).expanduser()
    if not source.strip():
        raise DRError("give the LeRobot dataset's folder (it holds meta/info.json)")
    if not out_dir.strip():
        raise DRError("give a new folder for the library to write")
    report = import_lerobot(src, out, LeRobotImportConfig(labels=labels, vlm=vlm), progress=progress)
    summary = report.summary()
    if report.library is not None:
        summary += (
            f"\n\nwritten to {out}; review it with Open the new library for review below, or "
            f"python3 app.py --library {out} (proposed labels show as 'proposed' until you edit "
            "them or Accept all)"
        )
    else:
        summary += "\n\nnothing was written"
    return summary


def export_lerobot_library(
    library: str | Path, out_dir: str, progress: Callable[[int, int, str], None] | None = None
) -> str:
    """``dr export-lerobot`` from the dashboard: this library as a LeRobot dataset at ``out_dir``."""
    from dr_core.data.lerobot import export_lerobot

    if not out_dir.strip():
        raise DRError("give a new folder for the LeRobot dataset")
    report = export_lerobot(library, Path(out_dir.strip()).expanduser(), progress=progress)
    return report.summary() + "\n\nlerobot loads it with LeRobotDataset(repo_id, root=<that folder>)"
