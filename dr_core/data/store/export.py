"""Export of every label as one JSON document (for sharing labels or re-importing them elsewhere)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from dr_core.data.store.connection import StoreBase
from dr_core.data.store.schema import FORMAT_NAME, SCHEMA_VERSION


class LabelExport(StoreBase):
    """All labels of the library, with their provenance."""

    def export_labels(self, path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
        """All labels as JSON-ready data ``{"demos": {id: {task, instruction, labels: [...]}}}``,
        written to ``path`` when given."""
        with self._lock:
            rows = self._conn.execute(
                "SELECT d.id, d.task, d.instruction, d.version, d.flagged, k.idx, k.label, "
                "k.label_source, k.label_at"
                " FROM demos d JOIN keyframes k ON k.demo_id = d.id WHERE k.idx > 0 ORDER BY "
                "d.task, d.id, k.idx"
            ).fetchall()
        demos: dict[str, Any] = {}
        for r in rows:
            d = demos.setdefault(
                r["id"],
                {
                    "task": r["task"],
                    "instruction": r["instruction"],
                    "version": r["version"],
                    "flagged": bool(r["flagged"]),
                    "labels": [],
                },
            )
            d["labels"].append(
                {
                    "segment": r["idx"] - 1,
                    "text": r["label"],
                    "source": r["label_source"],
                    "labeled_at": r["label_at"],
                }
            )
        out = {
            "format": f"{FORMAT_NAME}-labels",
            "schema_version": SCHEMA_VERSION,
            "suite": self._metadata.suite,
            "demos": demos,
        }
        if path is not None:
            Path(path).write_text(json.dumps(out, indent=2), encoding="utf-8")
        return out
