"""Object positions at o_0, as the Library tab edits them: one ``name: x, y, z`` line per
object (metres, in the frame of the gripper poses). A demo recorded with no positions (a
LeRobot or real-robot recording) gets them here, measured by hand; ICL prompts need them."""

from __future__ import annotations

import math
import re
from typing import Any

from dr_core.data.records import Demo
from dr_core.exceptions import DRError

REMOVE = ("none", "-")  # "bin: none" removes bin's position
_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_LINE_HELP = "one object per line as name: x, y, z (metres), or name: none to remove it"


def object_names(ws: Any, demo: Demo) -> set[str] | None:
    """The names a demo's objects may have: the library's task metadata, else the scene's
    (None: any name)."""
    meta = ws.store.metadata.tasks.get(demo.task)
    if meta is not None and meta.objects:
        return set(meta.objects)
    return set(demo.keyframes[0].scene) or None


def positions_text(demo: Demo, names: set[str] | None) -> str:
    """The text to edit: each recorded position, then ``name:`` for each known object with none."""
    scene = demo.keyframes[0].scene
    lines = [f"{n}: {', '.join(f'{v:.4f}' for v in s.position)}" for n, s in sorted(scene.items())]
    lines += [f"{n}: " for n in sorted(names or ()) if n not in scene]
    return "\n".join(lines)


def parse_positions(text: str, names: set[str] | None) -> dict[str, tuple[float, float, float] | None]:
    """``{name: (x, y, z) or None}`` from the edited text; lines with no value are skipped.
    ``names``: the task's object names where known (others are refused)."""
    out: dict[str, tuple[float, float, float] | None] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        name, sep, value = line.partition(":")
        name, value = name.strip(), value.strip()
        if not sep or not _NAME.match(name):
            raise DRError(f"line {n} {raw.strip()!r}: {_LINE_HELP}")
        if names is not None and name not in names:
            raise DRError(
                f"line {n}: {name!r} is not an object of this task; objects: {', '.join(sorted(names))}"
            )
        if not value:
            continue
        if value.lower() in REMOVE:
            out[name] = None
            continue
        try:
            xyz = tuple(float(v) for v in value.replace(",", " ").split())
        except ValueError:
            raise DRError(f"line {n}: {value!r} is not x, y, z in metres; {_LINE_HELP}") from None
        if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
            raise DRError(f"line {n}: {name} needs three finite numbers x, y, z, got {value!r}")
        out[name] = xyz  # type: ignore[assignment]
    if not out:
        raise DRError(f"no position given: {_LINE_HELP}")
    return out


def save_positions(ws: Any, demo_id: str, text: str, expected_version: int) -> tuple[int, str]:
    """Validate and save the edited positions of ``demo_id``'s o_0; returns (new version, status)."""
    positions = parse_positions(text, object_names(ws, ws.store.get_demo(demo_id)))
    version = ws.store.set_object_positions(demo_id, positions, expected_version=expected_version)
    ws.invalidate()
    set_, removed = [n for n, p in positions.items() if p], [n for n, p in positions.items() if p is None]
    parts = [f"set {', '.join(set_)}" if set_ else "", f"removed {', '.join(removed)}" if removed else ""]
    return version, f"object positions at o_0: {'; '.join(p for p in parts if p)} (version {version})"
