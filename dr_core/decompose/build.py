"""Build a skill library from the embedded MuJoCo suite's experts: record each expert demo,
cut it into keyframes, label its segments with the ground-truth annotator and store it.

Deterministic by seed (episode e of a task uses seed ``seed + e``, retried with
``seed + e + 100000 * attempt`` if the expert fails) and resumable: demos already in the
library are skipped, each new one is written in its own transaction.
"""

from __future__ import annotations

import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dr_core.exceptions import ConfigError, LibraryError

RETRY_STRIDE = 100_000


@dataclass
class BuildReport:
    out: Path
    added: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    retries: dict[str, int] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0


def build_library(
    out: str | Path,
    tasks: str | Sequence[str] = "seen",
    episodes_per_task: int = 5,
    seed: int = 0,
    cameras: Sequence[str] = ("front",),
    image_size: tuple[int, int] = (128, 128),
    annotate: bool = True,
    progress: bool = True,
    max_attempts: int = 5,
    display_cameras: Sequence[str] = (),
    display_size: tuple[int, int] = (256, 256),
    image_format: str = "png",
    command: str | None = None,
) -> BuildReport:
    """Build (or resume) a library of expert demos; returns what was added and skipped.

    ``cameras`` are stored at ``image_size`` (the first one feeds phi_vis); ``display_cameras``
    are stored again at ``display_size`` as ``<camera>_display`` for the dashboard. ``command``
    (the command line that built the library) is recorded in the metadata."""
    from tqdm import tqdm

    from dr_core.data.store import IMAGE_FORMATS, LibraryMetadata, LibraryStore, TaskMeta
    from dr_core.decompose.annotation.base import annotate_demo
    from dr_core.decompose.annotation.ground_truth import GroundTruthAnnotator
    from dr_core.envs.demos import collect_demo
    from dr_core.envs.exceptions import DemoError, ExpertError
    from dr_core.envs.mujoco import (
        SUITE_BOUNDS_MAX,
        SUITE_BOUNDS_MIN,
        SUITE_NAME,
        SUITE_ROT_STEP_DEG,
        SUITE_VOXELS,
    )
    from dr_core.envs.mujoco.env import MujocoEnv
    from dr_core.envs.mujoco.scene import CAMERAS
    from dr_core.envs.mujoco.tasks import task_info

    bad = [c for c in (*cameras, *display_cameras) if c not in CAMERAS]
    if bad:
        raise ConfigError(f"unknown camera(s) {bad}; valid cameras: {', '.join(CAMERAS)}")
    if image_format not in IMAGE_FORMATS:
        raise ConfigError(f"unknown --image-format {image_format!r}; valid: {', '.join(IMAGE_FORMATS)}")
    if episodes_per_task < 1:
        raise ConfigError(f"--episodes-per-task must be >= 1, got {episodes_per_task}")
    from dr_core.envs.mujoco.tasks import resolve_tasks

    names = resolve_tasks(tasks) if isinstance(tasks, str) else [*tasks]
    out = Path(out)
    start = time.perf_counter()
    metas = {n: TaskMeta.from_task_info(task_info(n)) for n in names}
    wanted = LibraryMetadata(
        suite=SUITE_NAME,
        bounds_min=SUITE_BOUNDS_MIN,
        bounds_max=SUITE_BOUNDS_MAX,
        voxels=SUITE_VOXELS,
        rot_step_deg=SUITE_ROT_STEP_DEG,
        tasks=metas,
        cameras=tuple(cameras),
        image_size=tuple(image_size),
        builder={
            "command": command
            or _command_line(
                names,
                tasks,
                episodes_per_task,
                seed,
                cameras,
                image_size,
                display_cameras,
                display_size,
                image_format,
                annotate,
            ),
            "seed": seed,
            "episodes_per_task": episodes_per_task,
            "annotator": "ground_truth" if annotate else None,
            "phi_vis_camera": cameras[0] if cameras else None,
            "display_cameras": list(display_cameras),
            "display_size": list(display_size) if display_cameras else None,
            "image_format": image_format,
        },
    )
    if (out / "library.db").exists():
        store = LibraryStore.open(out)
        have = store.metadata
        mismatch = [
            k
            for k in ("suite", "bounds_min", "bounds_max", "voxels", "rot_step_deg", "cameras", "image_size")
            if getattr(have, k) != getattr(wanted, k)
        ]
        if mismatch:
            store.close()
            raise LibraryError(
                f"cannot resume {out}: it was built with different {', '.join(mismatch)} "
                f"({', '.join(f'{k}={getattr(have, k)}' for k in mismatch)}); use a new --out"
            )
        if set(metas) - set(have.tasks):
            store.update_metadata(have.with_tasks(metas))
        for stale in (out / "images").glob(".tmp-*"):  # left by a run killed mid-write
            shutil.rmtree(stale, ignore_errors=True)
    else:
        store = LibraryStore.create(out, wanted)
    report = BuildReport(out=out)
    jobs = [(n, e) for n in names for e in range(episodes_per_task)]
    annotator = GroundTruthAnnotator()
    try:
        bar = tqdm(total=len(jobs), desc="build-library", unit="demo", disable=not progress, file=sys.stderr)
        envs: dict[str, MujocoEnv] = {}
        for name, e in jobs:
            demo_id = f"{name}-{e:04d}"
            bar.set_postfix_str(demo_id)
            if store.has_demo(demo_id):
                report.skipped.append(demo_id)
                bar.update(1)
                continue
            env = envs.get(name)
            if env is None:
                for other in envs.values():
                    other.close()
                envs = {name: MujocoEnv(name, cameras=tuple(cameras), image_size=tuple(image_size))}
                env = envs[name]
            variation = e % env.task.variation_count
            errors = []
            for attempt in range(max_attempts):
                try:
                    rec = collect_demo(
                        env,
                        seed=seed + e + RETRY_STRIDE * attempt,
                        variation=variation,
                        cameras=cameras,
                        demo_id=demo_id,
                        display_cameras=display_cameras,
                        display_size=display_size,
                    )
                    break
                except (ExpertError, DemoError) as err:
                    errors.append(str(err))
            else:
                report.failed[demo_id] = errors[-1]
                bar.update(1)
                continue
            if attempt:
                report.retries[demo_id] = attempt
            demo, changes = rec.demo, ()
            if annotate:
                result = annotate_demo(demo, annotator, env.task.movable_objects)
                demo, changes = result.demo, result.changes
            store.add_demo(
                demo,
                seed=rec.seed,
                initial_state=rec.initial_state,
                extra={
                    "dense_frames": rec.dense_frames,
                    "keyframe_frames": list(rec.keyframe_frames),
                    "descriptions": list(rec.descriptions),
                    "label_changes": [c.__dict__ for c in changes],
                    "style": dict(rec.initial_state.get("task_vars", {}).get("style", {})),
                },
                image_format=image_format,
            )
            report.added.append(demo_id)
            bar.update(1)
        bar.close()
        for env in envs.values():
            env.close()
    finally:
        store.close()
    report.seconds = time.perf_counter() - start
    return report


def _command_line(names, tasks, episodes, seed, cameras, size, display, display_size, fmt, annotate) -> str:
    """The ``dr build-library`` command that rebuilds this library (recorded in its metadata)."""
    spec = tasks if isinstance(tasks, str) else ",".join(names)
    parts = [
        "dr build-library",
        f"--tasks {spec}",
        f"--episodes-per-task {episodes}",
        f"--seed {seed}",
        f"--cameras {','.join(cameras)}",
        f"--image-size {size[0]}x{size[1]}",
    ]
    if display:
        parts += [
            f"--display-cameras {','.join(display)}",
            f"--display-size {display_size[0]}x{display_size[1]}",
        ]
    parts.append(f"--image-format {fmt}")
    if not annotate:
        parts.append("--no-annotate")
    return " ".join(parts) + " --out <library>"
