"""Label history with undo and redo.

Every label change is one row of ``label_history`` (who or what set it, when, the previous
value). Undo reverts the newest change not yet undone and records an ``undo`` entry; redo
re-applies the newest undo unless a new edit came after it. Each change bumps the demo's
``version`` (optimistic concurrency: see :class:`LabelConflictError`).
"""

from __future__ import annotations

import re
import sqlite3
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

from dr_core.data.store.connection import StoreBase
from dr_core.decompose.skills.labels import SkillLabel
from dr_core.exceptions import LibraryError


@dataclass(frozen=True, kw_only=True)
class LabelHistoryEntry:
    """One label change: segment ``segment`` (0-based) of ``demo_id`` went from ``old`` to ``new``."""

    id: int
    demo_id: str
    segment: int
    old: str | None
    new: str | None
    source: str
    changed_at: float
    note: str
    kind: str  # "set", "undo", "redo" or "review"
    undone: bool

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def write_label(
    c: sqlite3.Connection, demo_id: str, segment: int, label: str | None, source: str | None, now: float
) -> None:
    """Set one segment's stored label (0-based segment; ``None`` clears it)."""
    c.execute(
        "UPDATE keyframes SET label = ?, label_source = ?, label_at = ? WHERE demo_id = ? AND idx = ?",
        (label, source if label else None, now if label else None, demo_id, segment + 1),
    )


def record_change(
    c: sqlite3.Connection,
    demo_id: str,
    segment: int,
    old: str | None,
    new: str | None,
    source: str,
    now: float,
    note: str,
    kind: str,
) -> None:
    """Append one row to the label history."""
    c.execute(
        "INSERT INTO label_history"
        "(demo_id, segment, old_label, new_label, source, changed_at, note, kind)"
        " VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
        (demo_id, segment, old, new, source, now, note, kind),
    )


def bump_version(c: sqlite3.Connection, demo_id: str, version: int) -> int:
    """Store ``version + 1`` as the demo's version after a label change; returns it."""
    c.execute("UPDATE demos SET version = ? WHERE id = ?", (version + 1, demo_id))
    return version + 1


def revisit_change(
    c: sqlite3.Connection,
    demo_id: str,
    row: sqlite3.Row,
    *,
    kind: str,
    old: str | None,
    new: str | None,
    label_source: str,
    source: str,
    now: float,
) -> None:
    """Write ``new`` as the label of history row ``row``'s segment, with ``label_source`` as
    its source, and record the step from ``old`` as ``kind`` ("undo" or "redo") of that change."""
    write_label(c, demo_id, row["segment"], new, label_source, now)
    record_change(c, demo_id, row["segment"], old, new, source, now, f"{kind} of change {row['id']}", kind)


def entry_from_row(row: sqlite3.Row) -> LabelHistoryEntry:
    """The history entry of one ``label_history`` row."""
    return LabelHistoryEntry(
        id=row["id"],
        demo_id=row["demo_id"],
        segment=row["segment"],
        old=row["old_label"],
        new=row["new_label"],
        source=row["source"],
        changed_at=row["changed_at"],
        note=row["note"],
        kind=row["kind"],
        undone=bool(row["undone"]),
    )


class LabelHistory(StoreBase):
    """Setting labels, reading their history, undo and redo."""

    def _parse(self, label: SkillLabel | str | None) -> SkillLabel | None:
        if label is None or (isinstance(label, str) and not label.strip()):
            return None
        return label if isinstance(label, SkillLabel) else SkillLabel.parse(label, self.vocabulary)

    def set_labels(
        self,
        demo_id: str,
        labels: Mapping[int, SkillLabel | str | None] | Sequence[SkillLabel | str | None],
        *,
        source: str,
        expected_version: int | None = None,
        note: str = "",
    ) -> int:
        """Set labels of segments (0-based; a sequence sets all of them), in one transaction.

        ``None`` clears a label. Returns the demo's new version. Raises
        :class:`LabelConflictError` if ``expected_version`` is stale and
        :class:`~dr_core.exceptions.SkillLabelError` for a label that does not parse.
        """
        if not source:
            raise LibraryError("a label change needs a source (an annotator name or 'human')")
        items = dict(enumerate(labels)) if not isinstance(labels, Mapping) else dict(labels)
        parsed = {int(k): self._parse(v) for k, v in items.items()}  # parse before touching the db
        now = time.time()
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version)
            n = c.execute("SELECT num_segments FROM demos WHERE id = ?", (demo_id,)).fetchone()[0]
            if isinstance(labels, Sequence) and not isinstance(labels, Mapping) and len(items) != n:
                raise LibraryError(f"demo {demo_id!r} has {n} segments, got {len(items)} labels")
            changed = False
            for seg, lab in sorted(parsed.items()):
                if not 0 <= seg < n:
                    raise LibraryError(f"demo {demo_id!r} has segments 0..{n - 1}, got segment {seg}")
                old = c.execute(
                    "SELECT label FROM keyframes WHERE demo_id = ? AND idx = ?", (demo_id, seg + 1)
                ).fetchone()[0]
                new = str(lab) if lab else None
                if old == new:
                    continue
                changed = True
                write_label(c, demo_id, seg, new, source, now)
                record_change(c, demo_id, seg, old, new, source, now, note, "set")
            if changed:
                version = bump_version(c, demo_id, version)
        return version

    def set_label(
        self,
        demo_id: str,
        segment: int,
        label: SkillLabel | str | None,
        *,
        source: str,
        expected_version: int | None = None,
        note: str = "",
    ) -> int:
        """Set one segment's label (0-based segment index); see :meth:`set_labels`."""
        return self.set_labels(
            demo_id, {segment: label}, source=source, expected_version=expected_version, note=note
        )

    def label_history(
        self, demo_id: str | None = None, segment: int | None = None, limit: int | None = None
    ) -> list[LabelHistoryEntry]:
        """Label changes, newest first."""
        where, args = [], []
        if demo_id is not None:
            where.append("demo_id = ?")
            args.append(demo_id)
        if segment is not None:
            where.append("segment = ?")
            args.append(segment)
        sql = (
            "SELECT * FROM label_history"
            + (" WHERE " + " AND ".join(where) if where else "")
            + " ORDER BY id DESC"
        )
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        with self._lock:
            rows = self._conn.execute(sql, args).fetchall()
        return [entry_from_row(r) for r in rows]

    @staticmethod
    def _entry(row: sqlite3.Row, demo_id: str, undone: bool) -> LabelHistoryEntry:
        """The ``set`` change an undo or redo acted on, as it stands after it."""
        return replace(entry_from_row(row), demo_id=demo_id, kind="set", undone=undone)

    def undo_last(
        self, demo_id: str, *, source: str = "human", expected_version: int | None = None
    ) -> LabelHistoryEntry | None:
        """Revert the newest label change of ``demo_id`` not yet undone; returns it (None if
        there is nothing to undo). The revert itself is recorded as an ``undo`` entry."""
        now = time.time()
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version)
            row = c.execute(
                "SELECT * FROM label_history WHERE demo_id = ? AND kind = 'set' AND undone = 0 AND "
                "note != 'stored with the demo'"
                " ORDER BY id DESC LIMIT 1",
                (demo_id,),
            ).fetchone()
            if row is None:
                return None
            prev_source = c.execute(
                "SELECT source FROM label_history WHERE demo_id = ? AND segment = ? AND id < ? AND "
                "new_label IS ? ORDER BY id DESC LIMIT 1",
                (demo_id, row["segment"], row["id"], row["old_label"]),
            ).fetchone()
            revisit_change(
                c,
                demo_id,
                row,
                kind="undo",
                old=row["new_label"],
                new=row["old_label"],
                label_source=prev_source[0] if prev_source else source,
                source=source,
                now=now,
            )
            c.execute("UPDATE label_history SET undone = 1 WHERE id = ?", (row["id"],))
            bump_version(c, demo_id, version)
        return self._entry(row, demo_id, undone=True)

    def redo_last(
        self, demo_id: str, *, source: str = "human", expected_version: int | None = None
    ) -> LabelHistoryEntry | None:
        """Re-apply the change undone most recently; returns it (None if there is nothing to
        redo, including after a new edit, which clears the redo stack). Recorded as ``redo``."""
        now = time.time()
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version)
            # The newest undo not consumed by an earlier redo...
            undo_row = c.execute(
                "SELECT * FROM label_history WHERE demo_id = ? AND kind = 'undo' AND undone = 0"
                " ORDER BY id DESC LIMIT 1",
                (demo_id,),
            ).fetchone()
            if undo_row is None:
                return None
            # ... and no new edit since it.
            newer = c.execute(
                "SELECT 1 FROM label_history WHERE demo_id = ? AND kind = 'set' AND id > ? LIMIT 1",
                (demo_id, undo_row["id"]),
            ).fetchone()
            m = re.match(r"undo of change (\d+)$", undo_row["note"] or "")
            if newer is not None or m is None:
                return None
            row = c.execute("SELECT * FROM label_history WHERE id = ?", (int(m.group(1)),)).fetchone()
            revisit_change(
                c,
                demo_id,
                row,
                kind="redo",
                old=row["old_label"],
                new=row["new_label"],
                label_source=row["source"],
                source=source,
                now=now,
            )
            c.execute("UPDATE label_history SET undone = 0 WHERE id = ?", (row["id"],))
            c.execute("UPDATE label_history SET undone = 1 WHERE id = ?", (undo_row["id"],))
            bump_version(c, demo_id, version)
        return self._entry(row, demo_id, undone=False)
