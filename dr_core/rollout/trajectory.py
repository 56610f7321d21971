"""A rollout's executed motion, sampled in sim time, for real-time playback and later replay.

:class:`TrajectoryRecorder` is a controller tick hook: it keeps one frame (sim time, qpos and
every body's pose) per ``1/fps`` seconds of *sim* time, so a player that advances with the wall
clock shows the motion at its true speed however fast the episode was computed.
:class:`RecordedTrajectory` is the frozen result; ``save``/``load`` write one ``.npz`` file
(arrays only, no pickles) that a later session replays in the same 3D view.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.exceptions import DRError

FORMAT = "dr-trajectory/1"


class TrajectoryError(DRError):
    """A recording that cannot be read or played."""


@dataclass(frozen=True)
class RecordedTrajectory:
    """Frames of one episode; ``step[i]`` is the 1-based env step frame i belongs to (0: the
    start pose before the first step)."""

    meta: dict[str, Any]  # task, seed, variation, instruction, predictor, outcome, reason, steps
    times: np.ndarray  # (F,) sim seconds since the episode's reset
    step: np.ndarray  # (F,) int
    qpos: np.ndarray  # (F, nq)
    body_pos: np.ndarray  # (F, nbody, 3)
    body_quat: np.ndarray  # (F, nbody, 4) wxyz
    ee: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (S, 3) executed position per step

    def __len__(self) -> int:
        return len(self.times)

    @property
    def duration_s(self) -> float:
        return float(self.times[-1]) if len(self.times) else 0.0

    def frame_at(self, t: float) -> int:
        """The last frame at or before sim time ``t``."""
        if not len(self.times):
            raise TrajectoryError("the recording has no frames")
        return int(np.clip(np.searchsorted(self.times, t, side="right") - 1, 0, len(self.times) - 1))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".part")
        with open(tmp, "wb") as f:  # written aside, then renamed: a reader never sees half a file
            np.savez_compressed(
                f,
                meta=np.array(json.dumps({"format": FORMAT, **self.meta})),
                times=self.times.astype(np.float64),
                step=self.step.astype(np.int32),
                qpos=self.qpos.astype(np.float64),
                body_pos=self.body_pos.astype(np.float32),
                body_quat=self.body_quat.astype(np.float32),
                ee=self.ee.astype(np.float64),
            )
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RecordedTrajectory:
        path = Path(path)
        if not path.is_file():
            raise TrajectoryError(f"no recording at {path} (recordings are .npz files the Rollout tab saved)")
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                arrays = {k: z[k] for k in ("times", "step", "qpos", "body_pos", "body_quat", "ee")}
        except (OSError, ValueError, KeyError) as e:
            raise TrajectoryError(f"{path.name} is not a rollout recording ({FORMAT}): {e}") from None
        if meta.pop("format", None) != FORMAT:
            raise TrajectoryError(f"{path.name} is not a rollout recording (expected format {FORMAT})")
        n = len(arrays["times"])
        if n == 0 or any(len(arrays[k]) != n for k in ("step", "qpos", "body_pos", "body_quat")):
            raise TrajectoryError(f"{path.name}: the frame arrays are empty or of different lengths")
        return cls(meta=meta, **arrays)


class TrajectoryRecorder:
    """Controller tick hook (``hook(sim, phase, gripper_open)``) sampling frames in sim time.

    The episode thread appends; a player thread reads :meth:`snapshot` at any time.
    """

    def __init__(self, fps: float = 30.0):
        if fps <= 0:
            raise TrajectoryError(f"fps must be > 0, got {fps}")
        self.period = 1.0 / fps
        self._lock = threading.Lock()
        self._t0: float | None = None
        self._last = -np.inf
        self.step = 0  # the step being executed; the runner sets it before each env step
        self.times: list[float] = []
        self.steps: list[int] = []
        self.qpos: list[np.ndarray] = []
        self.body_pos: list[np.ndarray] = []
        self.body_quat: list[np.ndarray] = []
        self.ee: list[tuple[float, float, float]] = []
        self.finished = False

    def start(self, data: Any) -> None:
        """The episode's start pose (after its reset): sim time 0."""
        self._t0 = float(data.time)
        self._last = -np.inf
        self._add(data)

    def __call__(self, sim: Any, *_: Any) -> None:
        if self._t0 is None or self.finished:
            return
        if float(sim.data.time) - self._t0 - self._last >= self.period - 1e-9:
            self._add(sim.data)

    def end_step(self, data: Any, ee: tuple[float, float, float]) -> None:
        """A step ended: always keep its final pose (the pose the step's record reports)."""
        self._add(data, force=True)
        with self._lock:
            self.ee.append(tuple(float(v) for v in ee))

    def _add(self, data: Any, force: bool = False) -> None:
        t = float(data.time) - (self._t0 or 0.0)
        with self._lock:
            if self.times and t <= self.times[-1] + 1e-9:
                if not force:
                    return
                # the same instant: replace the frame (the step's final pose wins)
                for lst in (self.times, self.steps, self.qpos, self.body_pos, self.body_quat):
                    lst.pop()
            self.times.append(t)
            self.steps.append(self.step)
            self.qpos.append(np.array(data.qpos, dtype=np.float64))
            self.body_pos.append(np.array(data.xpos, dtype=np.float32))
            self.body_quat.append(np.array(data.xquat, dtype=np.float32))
            self._last = t

    def __len__(self) -> int:
        return len(self.times)

    @property
    def duration_s(self) -> float:
        return self.times[-1] if self.times else 0.0

    def snapshot(self, meta: dict[str, Any] | None = None) -> RecordedTrajectory:
        with self._lock:
            n = len(self.times)
            if n == 0:
                raise TrajectoryError("nothing was recorded (the episode never reset)")
            return RecordedTrajectory(
                meta=dict(meta or {}),
                times=np.array(self.times[:n]),
                step=np.array(self.steps[:n], dtype=np.int32),
                qpos=np.stack(self.qpos[:n]),
                body_pos=np.stack(self.body_pos[:n]),
                body_quat=np.stack(self.body_quat[:n]),
                ee=np.array(self.ee, dtype=np.float64).reshape(-1, 3),
            )
