"""Object positions at a demo's start (o_0) set by hand: measured for a recording that has
none (a LeRobot or real-robot demo), or corrected. ICL prompts need them."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence

from dr_core.data.store.connection import StoreBase
from dr_core.data.store.errors import LibraryCorruptError
from dr_core.exceptions import LibraryError


class SceneEdits(StoreBase):
    """Setting the object positions of a demo's first keyframe; each change bumps the version."""

    def set_object_positions(
        self,
        demo_id: str,
        positions: Mapping[str, Sequence[float] | None],
        *,
        expected_version: int | None = None,
    ) -> int:
        """Set (a position) or remove (None) each named object at o_0; objects not named keep
        theirs, and an object's orientation is kept. Returns the demo's new version."""
        checked: dict[str, list[float] | None] = {}
        for name, pos in positions.items():
            if pos is None:
                checked[name] = None
                continue
            p = [float(v) for v in pos]
            if len(p) != 3 or not all(math.isfinite(v) for v in p):
                raise LibraryError(
                    f"the position of {name!r} must be three finite numbers (x, y, z), got {pos}"
                )
            checked[name] = p
        with self._lock, self._tx() as c:
            version = self._check_version(c, demo_id, expected_version)
            row = c.execute("SELECT data FROM keyframes WHERE demo_id = ? AND idx = 0", (demo_id,)).fetchone()
            try:
                data = json.loads(row["data"])
                scene = dict(data.get("scene") or {})
            except (TypeError, ValueError, AttributeError) as e:
                raise LibraryCorruptError(f"demo {demo_id!r}: the first keyframe is damaged ({e})") from None
            for name, p in checked.items():
                if p is None:
                    scene.pop(name, None)
                else:
                    scene[name] = {**dict(scene.get(name) or {}), "position": p}
            data["scene"] = dict(sorted(scene.items()))
            c.execute(
                "UPDATE keyframes SET data = ? WHERE demo_id = ? AND idx = 0", (json.dumps(data), demo_id)
            )
            version += 1
            c.execute("UPDATE demos SET version = ? WHERE id = ?", (version, demo_id))
        return version
