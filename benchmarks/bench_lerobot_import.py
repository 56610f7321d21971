"""Import speed and memory of ``dr import-lerobot``: frames/s and peak RSS on a LeRobot dataset
of 50 episodes x 300 frames (128x128 video), written first with lerobot's own writer.

    python benchmarks/bench_lerobot_import.py
    python benchmarks/bench_lerobot_import.py --episodes 10 --frames 300 --keep /tmp/lerobot-bench

Each episode is a pick-and-place shaped stream: the end effector moves between 6 waypoints
at constant speed with a pause at each, the gripper closes after the second and opens after the fourth, joints
follow the pose; the image is a moving pattern. The import streams episodes one at a time
through the bridge, so peak memory should not grow with the dataset. Printed: wall time,
dataset frames per second, keyframes found, and the peak RSS of this process (the library
writer) and of the bridge process (lerobot, the video decoder).
"""

from __future__ import annotations

import argparse
import resource
import shlex
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from dr_core.data.lerobot import LeRobotBridge
from dr_core.decompose.importers.lerobot import LeRobotImportConfig, import_lerobot

NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz", "gripper"] + [f"joint_{i}" for i in range(7)]


def episode(rng: np.random.Generator, frames: int, size: int) -> dict[str, np.ndarray]:
    points = rng.uniform([0.3, -0.2, 0.05], [0.6, 0.2, 0.3], size=(6, 3))
    per = frames // 6
    pos, grip = [], []
    for i in range(6):
        a, b = points[i - 1] if i else points[0], points[i]
        moving = per - 4
        pos += [a + (b - a) * t for t in np.linspace(0, 1, moving)]  # constant speed
        pos += [b] * 4  # the pause the keyframe rule finds
        grip += [0.0 if 2 <= i < 4 else 1.0] * per
    pos += [pos[-1]] * (frames - len(pos))
    grip += [grip[-1]] * (frames - len(grip))
    p = np.asarray(pos)
    state = np.zeros((frames, len(NAMES)), np.float32)
    state[:, :3] = p
    state[:, 4] = 1.0  # pointing down
    state[:, 7] = grip
    state[:, 8:] = 4 * np.tanh(p @ rng.normal(size=(3, 7)))  # joints moving at ~0.5 rad/s
    yy, xx = np.mgrid[0:size, 0:size]
    images = np.empty((frames, size, size, 3), np.uint8)
    for f in range(frames):
        cx, cy = (p[f, :2] - [0.3, -0.2]) / [0.3, 0.4] * size
        blob = ((xx - cx) ** 2 + (yy - cy) ** 2 < (size / 8) ** 2).astype(np.uint8)
        images[f] = np.stack([blob * 220, (xx + f) % 256 // 2, np.full_like(blob, 90)], -1)
    return {"observation.state": state, "action": np.roll(state, -1, 0), "observation.images.front": images}


def write(root: Path, episodes: int, frames: int, size: int) -> float:
    feats = {
        "observation.state": {"dtype": "float32", "shape": [len(NAMES)], "names": NAMES},
        "action": {"dtype": "float32", "shape": [len(NAMES)], "names": NAMES},
        "observation.images.front": {
            "dtype": "video",
            "shape": [size, size, 3],
            "names": ["height", "width", "channels"],
        },
    }
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    with LeRobotBridge() as bridge:
        bridge.request(
            "create", root=str(root), repo_id="local/bench", fps=30, features=feats, robot_type="bench"
        )
        for i in range(episodes):
            path = bridge.scratch(f"ep{i}")
            np.savez(path, **episode(rng, frames, size))
            bridge.request("add_episode", path=path, task="put the red block on the plate")
            Path(path).unlink()
        bridge.request("finalize", subtasks=None)
    return time.perf_counter() - t


class ChildPeak:
    """The largest VmHWM (peak RSS) of this process's children while it runs (Linux /proc)."""

    def __init__(self) -> None:
        self.peak_kb = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def _poll(self) -> None:
        me = Path(f"/proc/{__import__('os').getpid()}/task")
        while not self._stop.wait(0.2):
            for children in me.glob("*/children"):
                for pid in children.read_text().split():
                    try:
                        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                            if line.startswith("VmHWM:"):
                                self.peak_kb = max(self.peak_kb, int(line.split()[1]))
                    except OSError:
                        pass

    def __enter__(self) -> ChildPeak:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--size", type=int, default=128, help="image height and width")
    p.add_argument("--keep", type=Path, help="write the dataset here and keep it (default: a temp folder)")
    args = p.parse_args()
    print("$ " + shlex.join(["python", "benchmarks/bench_lerobot_import.py", *sys.argv[1:]]))
    work = Path(tempfile.mkdtemp(prefix="bench-lerobot-"))
    root = args.keep or work / "dataset"
    try:
        if not (root / "meta" / "info.json").is_file():
            wrote = write(root, args.episodes, args.frames, args.size)
            print(f"wrote {args.episodes} x {args.frames} frames with lerobot's writer in {wrote:.1f} s")
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t = time.perf_counter()
        with ChildPeak() as bridge_peak:
            report = import_lerobot(root, work / "library", LeRobotImportConfig())
        wall = time.perf_counter() - t
        if not report.ok:
            print("\n".join(report.problems))
            return 1
        total = args.episodes * args.frames
        keyframes = sum(len(d.keyframes) for d in report.demos)
        host = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        child = bridge_peak.peak_kb / 1024
        print(f"import: {len(report.demos)} episodes, {total} frames, {keyframes} keyframes decoded")
        print(
            f"wall {wall:.1f} s  ->  {total / wall:.0f} dataset frames/s, {keyframes / wall:.1f} keyframes/s"
        )
        print(
            f"peak RSS: this process {host:.0f} MB (before the import {before / 1024:.0f} MB), "
            f"the lerobot bridge during the import {child:.0f} MB"
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
