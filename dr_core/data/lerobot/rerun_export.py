"""Write a demo of a library as a Rerun recording (``.rrd``), for users who inspect robot
data in Rerun. rerun-sdk comes with lerobot, so the recording is written in the LeRobot
bridge's process (:meth:`~dr_core.data.lerobot.bridge.Bridge.write_rrd`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dr_core.data.lerobot.client import LeRobotBridge, LeRobotError
from dr_core.data.lerobot.export import _image
from dr_core.data.store.layout import DISPLAY_SUFFIX


@dataclass(frozen=True, kw_only=True)
class RerunReport:
    path: Path
    demo_id: str
    keyframes: int
    cameras: tuple[str, ...]

    def summary(self) -> str:
        return (
            f"wrote {self.demo_id} ({self.keyframes} keyframes, cameras {', '.join(self.cameras) or 'none'}) "
            f"to {self.path}; open it with: rerun {self.path}"
        )


def export_rerun(
    library: str | Path, demo_id: str, out: str | Path, *, python: str | Path | None = None
) -> RerunReport:
    """Write demo ``demo_id`` of the library at ``library`` to the new file ``out`` (.rrd)."""
    from dr_core.data.store import LibraryStore
    from dr_core.data.store.errors import DemoNotFoundError

    out = Path(out).absolute()
    if out.suffix != ".rrd":
        raise LeRobotError(f"{out.name}: a Rerun recording's name ends in .rrd")
    if out.exists():
        raise LeRobotError(f"{out} already exists; give a new file")
    with LibraryStore.open(library) as store:
        try:
            demo = store.get_demo(demo_id)
        except DemoNotFoundError:
            ids = store.demo_ids()
            shown = ", ".join(ids[:5]) + (f" and {len(ids) - 5} more" if len(ids) > 5 else "")
            raise LeRobotError(f"no demo {demo_id!r} in {library}; it has {shown or 'none'}") from None
    kfs = demo.keyframes
    arrays = {
        "positions": np.array([k.gripper_pose.position for k in kfs], dtype=np.float64),
        "quats_wxyz": np.array([k.gripper_pose.quat_wxyz for k in kfs], dtype=np.float64),
        "gripper_open": np.array([float(k.gripper_open) for k in kfs]),
        "frames": np.array([k.frame for k in kfs], dtype=np.int64),
    }
    # A camera's display render (>= 256 px) where the library has one, else its feature image.
    for cam in sorted({c.removesuffix(DISPLAY_SUFFIX) for k in kfs for c in k.images}):
        for name in (cam + DISPLAY_SUFFIX, cam):
            if all(name in k.images for k in kfs):
                arrays[f"image/{cam}"] = np.stack([_image(k.images[name]) for k in kfs])
                break
    meta = {
        "id": demo.id,
        "task": demo.task,
        "instruction": demo.instruction,
        "labels": [str(k.label) if k.label else None for k in kfs],
        "actions": [list(k.action.discrete) if k.action else None for k in kfs],
        "objects": {n: list(s.position) for n, s in sorted(kfs[0].scene.items())},
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    with LeRobotBridge(python) as bridge:
        path = bridge.scratch("rerun")
        np.savez(path, **arrays)
        try:
            reply = bridge.request("write_rrd", path=str(partial), arrays=path, demo=meta)
        except LeRobotError:
            partial.unlink(missing_ok=True)
            raise
    partial.replace(out)
    return RerunReport(
        path=out, demo_id=demo.id, keyframes=int(reply["keyframes"]), cameras=tuple(reply["cameras"])
    )
