"""Demo records: adding a demo with its keyframes, labels and images (all or nothing), reading
it back, listing and deleting demos."""

from __future__ import annotations

import json
import os
import re
import shutil
import sqlite3
import time
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from dr_core.data.records import Demo, Keyframe
from dr_core.data.store.errors import DemoNotFoundError, LibraryCorruptError, _folder_error
from dr_core.data.store.images import ImageFiles, check_image_format
from dr_core.data.store.layout import DB_NAME, IMAGES_DIR
from dr_core.exceptions import LibraryError

_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,128}$")


def _check_id(demo_id: str) -> None:
    if not isinstance(demo_id, str) or not _ID_RE.match(demo_id):
        raise LibraryError(
            f"demo id {demo_id!r} must be 1-128 characters of letters, digits, '_', '-' or '.' "
            "(it names the demo's image folder)"
        )


@dataclass(frozen=True, kw_only=True)
class DemoSummary:
    """One row of :meth:`LibraryStore.list_demos`."""

    id: str
    task: str
    variation: int
    instruction: str
    num_segments: int
    num_labelled: int
    flagged: bool
    flag_note: str
    version: int
    seed: int | None
    split: str | None

    @property
    def fully_labelled(self) -> bool:
        return self.num_labelled == self.num_segments


class DemoRecords(ImageFiles):
    """Demos of the library: one row each, with its keyframes and image rows."""

    def add_demo(
        self,
        demo: Demo,
        *,
        seed: int | None = None,
        initial_state: Mapping[str, Any] | None = None,
        extra: Mapping[str, Any] | None = None,
        overwrite: bool = False,
        image_format: str = "png",
    ) -> None:
        """Store a demo with its keyframes, labels and in-memory images (written as
        ``image_format``: png, webp or jpeg), all or nothing."""
        _check_id(demo.id)
        check_image_format(image_format)
        with self._lock:
            exists = self.has_demo(demo.id)
            if exists and not overwrite:
                raise LibraryError(
                    f"demo {demo.id!r} is already in the library; pass overwrite=True to replace it"
                )
            images_root = self.root / IMAGES_DIR
            tmp = images_root / f".tmp-{uuid.uuid4().hex}"
            try:
                tmp.mkdir(parents=True)
            except OSError as e:
                raise (
                    _folder_error(e, self.root) or LibraryError(f"cannot write to {images_root}: {e}")
                ) from None
            try:
                rows_img = self._write_images(demo, tmp, image_format)
                now = time.time()
                with self._tx() as c:
                    if exists:
                        c.execute("DELETE FROM demos WHERE id = ?", (demo.id,))
                    c.execute(
                        "INSERT INTO demos(id, task, variation, instruction, num_segments, seed, "
                        "initial_state, extra, created_at)"
                        " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                        (
                            demo.id,
                            demo.task,
                            demo.variation,
                            demo.instruction,
                            demo.num_segments,
                            seed,
                            json.dumps(initial_state) if initial_state is not None else None,
                            json.dumps(dict(extra or {})),
                            now,
                        ),
                    )
                    for idx, kf in enumerate(demo.keyframes):
                        d = kf.to_dict()
                        d.pop("images", None)
                        d.pop("label", None)
                        lab = kf.label
                        c.execute(
                            "INSERT INTO keyframes(demo_id, idx, frame, data, label, label_source, "
                            "label_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                            (
                                demo.id,
                                idx,
                                kf.frame,
                                json.dumps(d),
                                str(lab) if lab else None,
                                lab.source if lab else None,
                                lab.labeled_at if lab else None,
                            ),
                        )
                        if lab is not None and idx > 0:
                            c.execute(
                                "INSERT INTO label_history(demo_id, segment, old_label, new_label, "
                                "source, changed_at, note)"
                                " VALUES (?, ?, NULL, ?, ?, ?, 'stored with the demo')",
                                (demo.id, idx - 1, str(lab), lab.source, lab.labeled_at or now),
                            )
                    c.executemany(
                        "INSERT INTO images(demo_id, idx, camera, path) VALUES (?, ?, ?, ?)", rows_img
                    )
                    final = images_root / demo.id
                    if final.exists():
                        shutil.rmtree(final)
                    if any(tmp.iterdir()):
                        os.replace(tmp, final)  # inside the transaction: a failed rename rolls back
            finally:
                if tmp.exists():
                    shutil.rmtree(tmp, ignore_errors=True)

    def has_demo(self, demo_id: str) -> bool:
        with self._lock:
            return self._conn.execute("SELECT 1 FROM demos WHERE id = ?", (demo_id,)).fetchone() is not None

    def demo_ids(self, task: str | None = None) -> list[str]:
        with self._lock:
            if task is None:
                return [r[0] for r in self._conn.execute("SELECT id FROM demos ORDER BY task, id")]
            return [
                r[0] for r in self._conn.execute("SELECT id FROM demos WHERE task = ? ORDER BY id", (task,))
            ]

    def __len__(self) -> int:
        with self._lock:
            return int(self._conn.execute("SELECT COUNT(*) FROM demos").fetchone()[0])

    def _row(self, demo_id: str) -> sqlite3.Row:
        row = self._conn.execute("SELECT * FROM demos WHERE id = ?", (demo_id,)).fetchone()
        if row is None:
            n = len(self)
            raise DemoNotFoundError(
                f"no demo {demo_id!r} in the library at {self.root} ({n} demos; list them with list_demos())"
            )
        return row

    def get_demo(self, demo_id: str) -> Demo:
        """The demo, its labels, and its images as absolute file paths."""
        with self._lock:
            row = self._row(demo_id)
            kfs = self._conn.execute(
                "SELECT * FROM keyframes WHERE demo_id = ? ORDER BY idx", (demo_id,)
            ).fetchall()
            imgs = self._conn.execute(
                "SELECT idx, camera, path FROM images WHERE demo_id = ?", (demo_id,)
            ).fetchall()
        by_idx: dict[int, dict[str, str]] = {}
        for r, target in zip(imgs, self._images_inside(r["path"] for r in imgs), strict=True):
            if target is not None:  # a path leaving the image folder is dropped (see images.py)
                by_idx.setdefault(r["idx"], {})[r["camera"]] = r["path"]
        keyframes = []
        for r in kfs:
            try:
                d = json.loads(r["data"])
                if not isinstance(d, dict):
                    raise TypeError(f"the row holds a JSON {type(d).__name__}, not an object")
                d["images"] = by_idx.get(r["idx"], {})
                d["label"] = (
                    {
                        "text": r["label"],
                        "source": r["label_source"] or "unknown",
                        "labeled_at": r["label_at"],
                    }
                    if r["label"]
                    else None
                )
                keyframes.append(Keyframe.from_dict(d, image_root=self.root))
            except (KeyError, TypeError, ValueError, AttributeError, RecursionError) as e:
                raise LibraryCorruptError(
                    f"demo {demo_id!r}, keyframe {r['idx']} in {self.root / DB_NAME} is damaged "
                    f"({type(e).__name__}: {str(e)[:200]}); a keyframe needs frame, gripper_pose "
                    "{position, quat_wxyz} and gripper_open. Delete the demo "
                    "(LibraryStore.delete_demo) or rebuild the library"
                ) from None
        try:
            return Demo(
                id=row["id"],
                task=row["task"],
                variation=row["variation"],
                instruction=row["instruction"],
                keyframes=tuple(keyframes),
            )
        except LibraryError as e:
            raise LibraryCorruptError(f"demo {demo_id!r} in {self.root / DB_NAME} is damaged: {e}") from None

    def demos(self, task: str | None = None) -> Iterator[Demo]:
        for demo_id in self.demo_ids(task):
            yield self.get_demo(demo_id)

    def demo_version(self, demo_id: str) -> int:
        with self._lock:
            return int(self._row(demo_id)["version"])

    def demo_seed(self, demo_id: str) -> int | None:
        with self._lock:
            return self._row(demo_id)["seed"]

    def initial_state(self, demo_id: str) -> dict[str, Any] | None:
        """The env state the demo started from (``env.reset(state=...)`` replays it)."""
        with self._lock:
            raw = self._row(demo_id)["initial_state"]
        return json.loads(raw) if raw else None

    def delete_demo(self, demo_id: str) -> None:
        with self._lock:
            self._row(demo_id)
            with self._tx() as c:
                c.execute("DELETE FROM demos WHERE id = ?", (demo_id,))
            shutil.rmtree(self.root / IMAGES_DIR / demo_id, ignore_errors=True)

    def list_demos(
        self,
        *,
        task: str | None = None,
        split: str | None = None,
        flagged: bool | None = None,
        labelled: bool | None = None,
        search: str | None = None,
        limit: int | None = None,
        offset: int = 0,
    ) -> list[DemoSummary]:
        """Demo summaries, filtered: by task, split (from metadata), flag, whether every segment
        is labelled, and a case-insensitive substring of the id or instruction."""
        where, args = [], []
        if task is not None:
            where.append("d.task = ?")
            args.append(task)
        if split is not None:
            tasks = [n for n, t in self._metadata.tasks.items() if t.split == split]
            where.append(f"d.task IN ({','.join('?' * len(tasks))})" if tasks else "0")
            args.extend(tasks)
        if flagged is not None:
            where.append("d.flagged = ?")
            args.append(int(flagged))
        if search:
            where.append("(LOWER(d.id) LIKE ? OR LOWER(d.instruction) LIKE ?)")
            args.extend([f"%{search.lower()}%"] * 2)
        sql = (
            "SELECT d.*, (SELECT COUNT(*) FROM keyframes k WHERE k.demo_id = d.id AND k.idx > 0 AND "
            "k.label IS NOT NULL)"
            " AS labelled FROM demos d"
            + (" WHERE " + " AND ".join(where) if where else "")
            + " ORDER BY d.task, d.id"
        )
        with self._lock:
            rows = self._conn.execute(sql, args).fetchall()
        out = []
        for r in rows:
            s = DemoSummary(
                id=r["id"],
                task=r["task"],
                variation=r["variation"],
                instruction=r["instruction"],
                num_segments=r["num_segments"],
                num_labelled=r["labelled"],
                flagged=bool(r["flagged"]),
                flag_note=r["flag_note"],
                version=r["version"],
                seed=r["seed"],
                split=self._metadata.tasks[r["task"]].split if r["task"] in self._metadata.tasks else None,
            )
            if labelled is None or s.fully_labelled == labelled:
                out.append(s)
        return out[offset : None if limit is None else offset + limit]
