"""RLBench import from the dashboard: the same importer as `dr import-rlbench`."""

from __future__ import annotations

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
