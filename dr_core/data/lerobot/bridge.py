"""The LeRobot side of the interchange: a child process that reads and writes LeRobot datasets
with the ``lerobot`` package's own classes.

It runs in the interpreter that has ``lerobot`` (``.venv-lerobot`` by default), so it imports
only the standard library, numpy, pandas, lerobot and rerun-sdk (which lerobot brings), never
``dr_core``; the host starts it by file path (so no module beside it may shadow one of those:
``rerun_export.py``, not ``rerun.py``). Requests come as JSON lines on stdin, one reply per
request as a JSON line on the protocol pipe (the original stdout; the process's own stdout goes
to stderr, since encoders and libraries print there). Arrays travel as ``.npz`` files in a
folder the host names.

A crash in native code (a video decoder, an encoder) ends this process, not the host.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import traceback
from pathlib import Path
from typing import Any

import numpy as np

READS = ("v2.1", "v3.0")  # v2.1 through lerobot's own converter, on a copy


class BridgeError(Exception):
    """A request this bridge refuses, with what is wrong and what is valid."""


class Bridge:
    def __init__(self) -> None:
        self.dataset: Any = None  # LeRobotDataset being read
        self.writer: Any = None  # LeRobotDataset being written
        self.root: Path | None = None

    # -- reading -------------------------------------------------------------------------------
    def open_read(self, root: str, repo_id: str, video_backend: str = "pyav") -> dict[str, Any]:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.root = Path(root)
        version = json.loads((self.root / "meta" / "info.json").read_text()).get("codebase_version")
        source = self._converted(self.root) if version == "v2.1" else self.root
        self.dataset = LeRobotDataset(repo_id, root=source, video_backend=video_backend)
        meta = self.dataset.meta
        episodes = []
        for ep in range(meta.total_episodes):
            row = meta.episodes[ep]
            tasks = row.get("tasks") or []
            episodes.append(
                {
                    "index": int(row["episode_index"]),
                    "length": int(row["length"]),
                    "from": int(row["dataset_from_index"]),
                    "to": int(row["dataset_to_index"]),
                    "tasks": [str(t) for t in tasks],
                }
            )
        subtasks = None
        if meta.subtasks is not None:
            subtasks = [str(s) for s in meta.subtasks.index]
        return {
            "codebase_version": str(meta.info.get("codebase_version")),
            "fps": int(meta.fps),
            "robot_type": meta.robot_type,
            "features": _jsonable(meta.features),
            "episodes": episodes,
            "subtasks": subtasks,
        }

    @staticmethod
    def _converted(root: Path) -> Path:
        """A v3.0 copy of the v2.1 dataset at ``root``, made by lerobot's converter in this
        process's folder (the host removes it); the dataset itself is left as it is."""
        from lerobot.datasets.v30.convert_dataset_v21_to_v30 import convert_dataset

        work = Path(tempfile.mkdtemp(prefix="v21-", dir=Path.cwd()))
        shutil.copytree(root, work / root.name)
        convert_dataset(repo_id=root.name, root=work, push_to_hub=False, force_conversion=True)
        return work / root.name

    def _episode_range(self, episode: int) -> tuple[int, int]:
        if self.dataset is None:
            raise BridgeError("no dataset is open; send open_read first")
        meta = self.dataset.meta
        if not 0 <= episode < meta.total_episodes:
            raise BridgeError(f"episode {episode} is not in the dataset (0..{meta.total_episodes - 1})")
        row = meta.episodes[episode]
        return int(row["dataset_from_index"]), int(row["dataset_to_index"])

    def read_episode(self, episode: int, columns: list[str], out: str) -> dict[str, Any]:
        """The episode's per-frame values of ``columns``, from the dataset's own table."""
        start, stop = self._episode_range(episode)
        table = self.dataset.hf_dataset
        missing = [c for c in columns if c not in table.column_names]
        if missing:
            raise BridgeError(f"columns {missing} are not in the data; it has {sorted(table.column_names)}")
        # Arrow, not datasets' numpy format: that one turns float64 into float32.
        rows = table.select_columns(columns).with_format("arrow")[start:stop]
        arrays = {c: np.asarray(rows.column(c).to_pylist()) for c in columns}
        np.savez(out, **arrays)
        return {"path": out, "length": stop - start}

    def read_frames(self, episode: int, frames: list[int], keys: list[str], out: str) -> dict[str, Any]:
        """Camera images at ``frames`` (indices within the episode), decoded by the dataset."""
        start, stop = self._episode_range(episode)
        bad = [f for f in frames if not 0 <= f < stop - start]
        if bad:
            raise BridgeError(f"frames {bad} are outside episode {episode} (0..{stop - start - 1})")
        images: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        for f in frames:
            try:
                item = self.dataset[start + f]
            except Exception as e:  # the decoder's errors do not say which file
                videos = [
                    str(self.dataset.meta.get_video_file_path(episode, k))
                    for k in keys
                    if k in self.dataset.meta.video_keys
                ]
                raise BridgeError(
                    f"cannot decode frame {f} of episode {episode} from {', '.join(videos) or 'its images'} "
                    f"({type(e).__name__}: {e}); the video may be truncated or corrupt"
                ) from None
            for k in keys:
                if k not in item:
                    raise BridgeError(
                        f"camera key {k!r} is not in the dataset's items; it has {sorted(item)}"
                    )
                images[k].append(_to_uint8_hwc(item[k]))
        np.savez(
            out, **{k: np.stack(v) if v else np.zeros((0, 1, 1, 3), np.uint8) for k, v in images.items()}
        )
        return {"path": out, "frames": len(frames)}

    # -- writing -------------------------------------------------------------------------------
    def create(
        self, root: str, repo_id: str, fps: int, features: dict[str, Any], robot_type: str | None
    ) -> dict[str, Any]:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        for spec in features.values():
            spec["shape"] = tuple(spec["shape"])
        self.root = Path(root)
        self.writer = LeRobotDataset.create(
            repo_id, fps=fps, root=self.root, features=features, robot_type=robot_type, use_videos=True
        )
        return {"root": str(self.root)}

    def add_episode(self, path: str, task: str) -> dict[str, Any]:
        if self.writer is None:
            raise BridgeError("no dataset is being written; send create first")
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        n = len(next(iter(arrays.values())))
        for i in range(n):
            self.writer.add_frame({k: v[i] for k, v in arrays.items()} | {"task": task})
        self.writer.save_episode()
        return {"frames": n}

    def finalize(self, subtasks: list[str] | None) -> dict[str, Any]:
        if self.writer is None:
            raise BridgeError("no dataset is being written; send create first")
        self.writer.finalize()
        if subtasks is not None:
            import pandas as pd

            # The layout lerobot reads: indexed by the subtask's text, row i is subtask_index i.
            frame = pd.DataFrame(
                {"subtask_index": range(len(subtasks))}, index=pd.Index(subtasks, name="subtask")
            )
            frame.to_parquet(self.root / "meta" / "subtasks.parquet")
        self.writer = None
        return {"root": str(self.root)}

    # -- Rerun ---------------------------------------------------------------------------------
    def write_rrd(self, path: str, arrays: str, demo: dict[str, Any]) -> dict[str, Any]:
        """A demo as a Rerun recording at ``path``: the gripper pose, gripper state, action and
        skill label at each keyframe (timelines ``frame`` and ``keyframe``), the camera images,
        the object positions at o_0 and the keyframe path. rerun-sdk comes with lerobot."""
        import rerun as rr

        with np.load(arrays) as data:
            a = {k: data[k] for k in data.files}
        rec = rr.RecordingStream("decompose_recompose", recording_id=str(demo["id"]))
        rec.save(path)
        rec.log("instruction", rr.TextDocument(f"{demo['task']}: {demo['instruction']}"), static=True)
        objects = demo.get("objects") or {}
        if objects:
            rec.log(
                "world/objects",
                rr.Points3D(list(objects.values()), labels=list(objects), radii=0.02),
                static=True,
            )
        rec.log("world/keyframe_path", rr.LineStrips3D([a["positions"].tolist()]), static=True)
        cameras = sorted(k.split("/", 1)[1] for k in a if k.startswith("image/"))
        for k in range(len(a["positions"])):
            rec.set_time("frame", sequence=int(a["frames"][k]))
            rec.set_time("keyframe", sequence=k)
            w, x, y, z = (float(v) for v in a["quats_wxyz"][k])
            rec.log(
                "world/gripper",
                rr.Transform3D(
                    translation=a["positions"][k].tolist(), quaternion=rr.Quaternion(xyzw=[x, y, z, w])
                ),
            )
            rec.log("world/gripper/tip", rr.Points3D([[0.0, 0.0, 0.0]], radii=0.01))
            rec.log("gripper_open", rr.Scalars(float(a["gripper_open"][k])))
            label, action = demo["labels"][k], demo["actions"][k]
            if label:
                rec.log("skill", rr.TextLog(f"segment {k}: {label}"))
            if action:
                rec.log("action", rr.TextLog(str(action)))
            for cam in cameras:
                rec.log(f"camera/{cam}", rr.Image(a[f"image/{cam}"][k]))
        rec.flush()
        del rec
        return {"path": path, "keyframes": len(a["positions"]), "cameras": cameras}


def _to_uint8_hwc(value: Any) -> np.ndarray:
    a = value.numpy() if hasattr(value, "numpy") else np.asarray(value)
    if a.ndim == 3 and a.shape[0] in (1, 3) and a.shape[-1] not in (1, 3):
        a = np.moveaxis(a, 0, -1)  # lerobot's items are C x H x W
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, axis=-1)
    return a


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def main() -> int:
    # The protocol pipe is the stdout the host gave; everything printed by us or by native
    # code after this goes to stderr.
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    bridge = Bridge()
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            request = json.loads(line)
            op = request.pop("op")
            if op == "close":
                proto.write(json.dumps({"ok": True}) + "\n")
                return 0
            if op.startswith("_") or not callable(getattr(bridge, op, None)):
                raise BridgeError(f"unknown request {op!r}")
            reply = {"ok": True, **getattr(bridge, op)(**request)}
        except BridgeError as e:
            reply = {"ok": False, "kind": "request", "error": str(e)}
        except Exception as e:  # lerobot's own errors, reported whole to the host
            reply = {
                "ok": False,
                "kind": type(e).__name__,
                "error": f"{type(e).__name__}: {e}",
                "trace": traceback.format_exc(limit=6),
            }
        proto.write(json.dumps(reply) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
