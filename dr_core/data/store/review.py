"""Review marks and flags: a person's "every label checked" mark, and a flag asking for review.

A review mark is a ``review`` entry in the label history, so any later label change makes
the demo unreviewed again without a second bookkeeping place.
"""

from __future__ import annotations

import time

from dr_core.data.store.connection import StoreBase
from dr_core.data.store.history import record_change


class ReviewMarks(StoreBase):
    """Marking demos reviewed and flagging them; each bumps the demo's version."""

    def mark_reviewed(
        self, demo_id: str, *, source: str = "human", expected_version: int | None = None
    ) -> int:
        """Record that a person checked every label of the demo as it is; returns the new version."""
        now = time.time()
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version) + 1
            record_change(c, demo_id, -1, None, None, source, now, "labels reviewed", "review")
            c.execute("UPDATE demos SET version = ? WHERE id = ?", (version, demo_id))
        return version

    def reviewed_ids(self) -> set[str]:
        """Demos whose latest history entry is a review (no label change since)."""
        with self._lock:
            rows = self._conn.execute(
                "SELECT demo_id, kind FROM label_history h WHERE id = (SELECT MAX(id) FROM label_history"
                " WHERE demo_id = h.demo_id)"
            ).fetchall()
        return {r["demo_id"] for r in rows if r["kind"] == "review"}

    # -- flags ------------------------------------------------------------------------------
    def set_flag(
        self, demo_id: str, flagged: bool, note: str = "", *, expected_version: int | None = None
    ) -> int:
        """Flag a demo for review (or clear the flag); returns the new version."""
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version) + 1
            c.execute(
                "UPDATE demos SET flagged = ?, flag_note = ?, version = ? WHERE id = ?",
                (int(bool(flagged)), note if flagged else "", version, demo_id),
            )
        return version
