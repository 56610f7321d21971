"""Every label as one JSON document, and the import of such a document into a library.

The export is lossless: each demo's labels with their source and time, its flag and flag note,
whether it is marked reviewed, and its whole label history (undo and redo included). Importing
it into a copy of the library the labels came from (the same demo ids, tasks and segments)
reproduces all of it, so ``export -> import into a fresh copy -> export`` gives the same
document.

Segments are numbered from 1, as the dashboard numbers them: segment k is the motion from
keyframe k-1 to keyframe k ("saved segment 3" is ``"segment": 3``). History entries are
numbered per demo from 1, oldest first (``"change"``); an undo or redo note names the change it
reverts by that number ("undo of change 4"), so the document does not depend on the database's
row ids. ``export_version`` names this layout (:data:`EXPORT_VERSION`)::

    {"format": "dr-library-labels", "export_version": 2, "schema_version": 1,
     "segment_numbering": "...", "suite": "...",
     "demos": {"<id>": {"task", "instruction", "num_segments", "version", "flagged",
                        "flag_note", "reviewed",
                        "labels": [{"segment", "text", "source", "labeled_at"}, ...],
                        "history": [{"change", "segment", "kind", "old", "new", "source",
                                     "changed_at", "note", "undone"}, ...]}}}
"""

from __future__ import annotations

import json
import os
import re
import sqlite3
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dr_core.data.store.connection import StoreBase
from dr_core.data.store.schema import FORMAT_NAME, SCHEMA_VERSION
from dr_core.decompose.skills.labels import SkillLabel
from dr_core.exceptions import LibraryError, SkillLabelError

EXPORT_FORMAT = f"{FORMAT_NAME}-labels"
EXPORT_VERSION = 2
SEGMENT_NUMBERING = (
    "segments are numbered from 1 as the dashboard numbers them: segment k is the motion from "
    "keyframe k-1 to keyframe k; a review mark has segment null"
)
HISTORY_KINDS = ("set", "undo", "redo", "review")
_CHUNK = 500  # demo ids per query, well below SQLite's parameter limit
_REFERENCE = re.compile(r"^(undo|redo) of change (\d+)$")  # the note of an undo or redo entry
_DEMO_KEYS = (
    "task",
    "instruction",
    "num_segments",
    "version",
    "flagged",
    "flag_note",
    "reviewed",
    "labels",
    "history",
)


@dataclass(frozen=True, kw_only=True)
class LabelImport:
    """What an import did: the demos it changed and those already as the document says."""

    changed: tuple[str, ...]
    unchanged: tuple[str, ...]

    def __str__(self) -> str:
        return f"imported labels of {len(self.changed)} demo(s); {len(self.unchanged)} already matched"


def _demo_records(c: sqlite3.Connection, demo_ids: list[str] | None = None) -> dict[str, dict[str, Any]]:
    """The export entry of each demo (all of them, or ``demo_ids``), read through ``c``."""
    if demo_ids is not None and len(demo_ids) > _CHUNK:  # SQLite caps the parameters of a query
        out: dict[str, dict[str, Any]] = {}
        for i in range(0, len(demo_ids), _CHUNK):
            out.update(_demo_records(c, demo_ids[i : i + _CHUNK]))
        return out
    ids = demo_ids or []
    among = "" if demo_ids is None else f"IN ({','.join('?' * len(ids))})"
    demos: dict[str, dict[str, Any]] = {}
    for r in c.execute(
        "SELECT id, task, instruction, num_segments, version, flagged, flag_note FROM demos"
        + (f" WHERE id {among}" if among else "")
        + " ORDER BY task, id",
        ids,
    ):
        demos[r["id"]] = {
            "task": r["task"],
            "instruction": r["instruction"],
            "num_segments": r["num_segments"],
            "version": r["version"],
            "flagged": bool(r["flagged"]),
            "flag_note": r["flag_note"],
            "reviewed": False,
            "labels": [],
            "history": [],
        }
    for r in c.execute(
        "SELECT demo_id, idx, label, label_source, label_at FROM keyframes WHERE idx > 0"
        + (f" AND demo_id {among}" if among else "")
        + " ORDER BY demo_id, idx",
        ids,
    ):
        demos[r["demo_id"]]["labels"].append(
            {
                "segment": r["idx"],
                "text": r["label"],
                "source": r["label_source"],
                "labeled_at": r["label_at"],
            }
        )
    numbers: dict[int, int] = {}  # history row id -> the demo's change number
    for r in c.execute(
        "SELECT * FROM label_history" + (f" WHERE demo_id {among}" if among else "") + " ORDER BY id", ids
    ):
        history = demos[r["demo_id"]]["history"]
        numbers[r["id"]] = len(history) + 1
        note = r["note"]
        m = _REFERENCE.match(note) if r["kind"] in ("undo", "redo") else None
        if m and int(m.group(2)) in numbers:
            note = f"{m.group(1)} of change {numbers[int(m.group(2))]}"
        history.append(
            {
                "change": len(history) + 1,
                "segment": None if r["kind"] == "review" else r["segment"] + 1,
                "kind": r["kind"],
                "old": r["old_label"],
                "new": r["new_label"],
                "source": r["source"],
                "changed_at": r["changed_at"],
                "note": note,
                "undone": bool(r["undone"]),
            }
        )
    for d in demos.values():
        d["reviewed"] = bool(d["history"]) and d["history"][-1]["kind"] == "review"
    return demos


class LabelExport(StoreBase):
    """All labels of the library, with their provenance, out to JSON and back in."""

    def export_labels(self, path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
        """Every demo's labels, flag, review mark and label history as JSON-ready data (the
        module docstring has the layout), written to ``path`` when given."""
        with self._lock:
            demos = _demo_records(self._conn)
        out = {
            "format": EXPORT_FORMAT,
            "export_version": EXPORT_VERSION,
            "schema_version": SCHEMA_VERSION,
            "segment_numbering": SEGMENT_NUMBERING,
            "suite": self._metadata.suite,
            "demos": demos,
        }
        if path is not None:
            path = Path(path)
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text(json.dumps(out, indent=2), encoding="utf-8")
            tmp.replace(path)  # a reader never sees half a file
        return out

    def import_labels(self, source: str | os.PathLike[str] | Mapping[str, Any]) -> LabelImport:
        """Make the labels, flags, review marks and label history of every demo in an export
        (a file or its parsed data) what the export says, in one transaction.

        The library must hold each exported demo with the same task and number of segments;
        demos the export does not name are left alone. A demo already as exported is not
        touched; a changed one gets version ``max(its version + 1, the exported version)``, so
        an edit based on the state before the import is refused as stale. Raises
        :class:`LibraryError` naming the demo and field of the first problem, before writing.
        """
        where = str(source) if not isinstance(source, Mapping) else "the export"
        data = _read_export(source)
        demos = data["demos"]
        for demo_id, entry in demos.items():
            _check_demo(where, demo_id, entry, self)
        changed, unchanged = [], []
        with self._lock, self._tx() as c:
            current = _demo_records(c, list(demos))
            missing = sorted(set(demos) - set(current))
            if missing:
                raise LibraryError(
                    f"{where}: {len(missing)} demo(s) are not in the library at {self.root}: "
                    f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}; import into a copy of "
                    "the library the labels were exported from"
                )
            for demo_id, entry in demos.items():
                have = current[demo_id]
                for key in ("task", "num_segments"):
                    if have[key] != entry[key]:
                        raise LibraryError(
                            f"{where}: demo {demo_id!r} has {key} {entry[key]!r} in the export but "
                            f"{have[key]!r} in the library at {self.root}"
                        )
                if {k: v for k, v in have.items() if k != "version"} == {
                    k: v for k, v in entry.items() if k != "version"
                }:
                    unchanged.append(demo_id)
                    continue
                _write_demo(c, demo_id, entry, max(have["version"] + 1, entry["version"]))
                changed.append(demo_id)
        return LabelImport(changed=tuple(changed), unchanged=tuple(unchanged))


def _write_demo(c: sqlite3.Connection, demo_id: str, entry: Mapping[str, Any], version: int) -> None:
    for lab in entry["labels"]:
        c.execute(
            "UPDATE keyframes SET label = ?, label_source = ?, label_at = ? WHERE demo_id = ? AND idx = ?",
            (lab["text"], lab["source"], lab["labeled_at"], demo_id, lab["segment"]),
        )
    c.execute(
        "UPDATE demos SET flagged = ?, flag_note = ?, version = ? WHERE id = ?",
        (int(entry["flagged"]), entry["flag_note"], version, demo_id),
    )
    c.execute("DELETE FROM label_history WHERE demo_id = ?", (demo_id,))
    row_of: dict[int, int] = {}  # change number -> its new row id
    for h in entry["history"]:
        note = h["note"]
        m = _REFERENCE.match(note) if h["kind"] in ("undo", "redo") else None
        if m:
            note = f"{m.group(1)} of change {row_of[int(m.group(2))]}"
        cur = c.execute(
            "INSERT INTO label_history(demo_id, segment, old_label, new_label, source, changed_at, note, "
            "kind, undone) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                demo_id,
                -1 if h["segment"] is None else h["segment"] - 1,
                h["old"],
                h["new"],
                h["source"],
                h["changed_at"],
                note,
                h["kind"],
                int(h["undone"]),
            ),
        )
        row_of[h["change"]] = int(cur.lastrowid or 0)


# -- reading and checking a document (nothing is written until all of it is checked) ----------
def _read_export(source: str | os.PathLike[str] | Mapping[str, Any]) -> Mapping[str, Any]:
    if isinstance(source, Mapping):
        data: Any = source
        where = "the export"
    else:
        where = str(source)
        try:
            data = json.loads(Path(source).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise LibraryError(f"label export not found: {source}") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
            raise LibraryError(f"{source} is not a JSON label export: {str(e)[:200]}") from None
    if not isinstance(data, Mapping) or data.get("format") != EXPORT_FORMAT:
        raise LibraryError(f'{where} is not a label export (expected "format": "{EXPORT_FORMAT}")')
    version = data.get("export_version")
    if version != EXPORT_VERSION:
        raise LibraryError(
            f"{where} has export_version {version!r}; this dr_core imports version {EXPORT_VERSION} "
            "(segments numbered from 1, with flags, review marks and label history): export the "
            "labels again with this version"
        )
    if not isinstance(data.get("demos"), Mapping):
        raise LibraryError(f'{where}: "demos" must be an object of demo id -> labels')
    return data


def _fail(where: str, demo_id: str, what: str) -> LibraryError:
    return LibraryError(f"{where}: demo {demo_id!r}: {what}")


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check_demo(where: str, demo_id: str, entry: Any, store: StoreBase) -> None:
    """Raise a LibraryError naming the field when ``entry`` is not a well-formed demo entry."""
    if not isinstance(entry, Mapping):
        raise _fail(where, demo_id, "must be an object")
    missing = [k for k in _DEMO_KEYS if k not in entry]
    if missing:
        raise _fail(where, demo_id, f"lacks {', '.join(missing)} (an entry has {', '.join(_DEMO_KEYS)})")
    n = entry["num_segments"]
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise _fail(where, demo_id, f"num_segments must be a positive integer, got {n!r}")
    v = entry["version"]
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise _fail(where, demo_id, f"version must be a positive integer, got {v!r}")
    for key in ("flagged", "reviewed"):
        if not isinstance(entry[key], bool):
            raise _fail(where, demo_id, f"{key} must be true or false, got {entry[key]!r}")
    if not isinstance(entry["flag_note"], str):
        raise _fail(where, demo_id, f"flag_note must be text, got {entry['flag_note']!r}")
    labels = entry["labels"]
    if not isinstance(labels, list) or [
        lab.get("segment") if isinstance(lab, Mapping) else None for lab in labels
    ] != list(range(1, n + 1)):
        raise _fail(where, demo_id, f"labels must list segments 1..{n} in order, one entry each")
    for lab in labels:
        _check_label(where, demo_id, lab, store)
    history = entry["history"]
    if not isinstance(history, list):
        raise _fail(where, demo_id, "history must be a list")
    for i, h in enumerate(history, start=1):
        _check_change(where, demo_id, i, h, n)
    last_review = bool(history) and history[-1]["kind"] == "review"
    if entry["reviewed"] != last_review:
        raise _fail(
            where,
            demo_id,
            f"reviewed is {str(entry['reviewed']).lower()} but its history "
            f"{'ends with' if last_review else 'does not end with'} a review mark",
        )


def _check_label(where: str, demo_id: str, lab: Mapping[str, Any], store: StoreBase) -> None:
    seg, text = lab["segment"], lab.get("text")
    if text is None:
        if lab.get("source") is not None or lab.get("labeled_at") is not None:
            raise _fail(where, demo_id, f"segment {seg} has no text but a source or time")
        return
    if not isinstance(text, str):
        raise _fail(where, demo_id, f"segment {seg}: text must be a label or null, got {text!r}")
    try:
        parsed = SkillLabel.parse(text, store.vocabulary)
    except SkillLabelError as e:
        raise _fail(where, demo_id, f"segment {seg}: {e}") from None
    if str(parsed) != text:
        raise _fail(where, demo_id, f"segment {seg}: write the label as {str(parsed)!r}, not {text!r}")
    if not isinstance(lab.get("source"), str) or not lab["source"]:
        raise _fail(where, demo_id, f"segment {seg}: a label needs a source (an annotator or 'human')")
    if lab.get("labeled_at") is not None and not _is_num(lab["labeled_at"]):
        raise _fail(where, demo_id, f"segment {seg}: labeled_at must be a time in seconds or null")


def _check_change(where: str, demo_id: str, i: int, h: Any, n: int) -> None:
    if not isinstance(h, Mapping) or h.get("change") != i:
        raise _fail(where, demo_id, f"history entry {i} must be an object with change {i}")
    what = f"history change {i}"
    if h.get("kind") not in HISTORY_KINDS:
        raise _fail(
            where, demo_id, f"{what}: kind must be one of {', '.join(HISTORY_KINDS)}, got {h.get('kind')!r}"
        )
    seg = h.get("segment")
    if h["kind"] == "review":
        if seg is not None:
            raise _fail(where, demo_id, f"{what}: a review mark has segment null, got {seg!r}")
    elif not isinstance(seg, int) or isinstance(seg, bool) or not 1 <= seg <= n:
        raise _fail(where, demo_id, f"{what}: segment must be 1..{n}, got {seg!r}")
    for key in ("old", "new"):
        if h.get(key) is not None and not isinstance(h[key], str):
            raise _fail(where, demo_id, f"{what}: {key} must be a label or null, got {h[key]!r}")
    if not isinstance(h.get("source"), str) or not h["source"]:
        raise _fail(where, demo_id, f"{what}: source must be a non-empty name")
    if not _is_num(h.get("changed_at")):
        raise _fail(where, demo_id, f"{what}: changed_at must be a time in seconds")
    if not isinstance(h.get("note"), str):
        raise _fail(where, demo_id, f"{what}: note must be text")
    if not isinstance(h.get("undone"), bool):
        raise _fail(where, demo_id, f"{what}: undone must be true or false")
    m = _REFERENCE.match(h["note"]) if h["kind"] in ("undo", "redo") else None
    if m and not 1 <= int(m.group(2)) < i:
        raise _fail(where, demo_id, f"{what}: {h['note']!r} must name an earlier change (1..{i - 1})")
