"""Import a LeRobot dataset (format v3.0, or v2.1 through lerobot's converter) into a skill
library, reading it with lerobot's own :class:`LeRobotDataset` in the bridge process
(:mod:`dr_core.data.lerobot`).

Per episode, streamed one at a time:

1. the state and gripper channels come from the dataset's table; the gripper is open where
   its value is at or above ``gripper_closed_below`` (default: the middle of the episode's
   range, or 0.5 for a 0/1 channel);
2. keyframes: the dataset's own segmentation where it has one (``dr.keyframe_frame`` of a
   dataset this package wrote, or runs of ``subtask_index``), else the paper's rule on the
   gripper and the state's velocities (:func:`~dr_core.decompose.keyframes.discover_keyframes`);
3. images are decoded by lerobot at the keyframes only;
4. labels: the dataset's subtask texts where it has them, else proposals of the rule
   annotator (:mod:`~dr_core.decompose.annotation.rules`), stored as proposals to review.

Object positions are optional (a JSON of episode -> name -> [x, y, z] at o_0). The library is
written to a temporary folder and renamed into place when every episode has been read, so a
failed import leaves no library behind.
"""

from __future__ import annotations

import json
import re
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from dr_core.actions import EULER_SEQ, ActionCodec
from dr_core.data.lerobot import LeRobotBridge, LeRobotError, choose_keys, read_info
from dr_core.data.lerobot.layout import (
    DISCRETE_KEY,
    KEYFRAME_KEY,
    SIDECAR,
    SUBTASK_KEY,
    UNLABELLED,
    DatasetInfo,
    FeatureKeys,
)
from dr_core.data.records import Action, Demo, Keyframe, ObjectState, Pose
from dr_core.decompose.annotation import annotate_demo
from dr_core.decompose.annotation.rules import RuleAnnotator, noun_phrases
from dr_core.decompose.annotation.vlm import VLMAnnotator
from dr_core.decompose.keyframes import discover_keyframes
from dr_core.decompose.skills import SkillLabel, default_vocabulary
from dr_core.exceptions import DRError

LABEL_MODES = ("auto", "rules", "vlm", "none")
VLM_NEEDED = (
    "labels 'vlm' needs a vision-language model: --vlm transformers-vlm:<local Qwen2.5-VL folder>, "
    "or --vlm openai:<model> --vlm-base-url <endpoint> (vLLM serving Qwen2.5-VL)"
)
SUITE = "lerobot"
DOWN = (0.0, 1.0, 0.0, 0.0)  # quat_wxyz of a gripper pointing down, for poses with no orientation
BOUNDS_MARGIN_M = 0.05


@dataclass(frozen=True, kw_only=True)
class LeRobotImportConfig:
    """How to read a LeRobot dataset into demos.

    Args:
        state_key, gripper_key, image_keys: feature keys (default: guessed from the names).
        gripper_closed_below: a gripper value below this is closed.
        objects: episode index (or ``"*"``) -> object name -> [x, y, z] at o_0.
        codec: the action codec (default: the exporting library's, else the data's box).
        labels: ``auto`` (the dataset's subtasks, else rules), ``rules``, ``vlm`` (proposed by
            ``vlm``) or ``none``.
        vlm: the LLM client (one that takes images) that proposes labels when ``labels="vlm"``.
        episodes: import only these episode indices.
        allow_no_gripper_change: accept episodes whose gripper never changes (push/press tasks).
        stop_atol, stop_buffer: the keyframe rule's stop detection (state units per second).
    """

    state_key: str | None = None
    gripper_key: str | None = None
    image_keys: tuple[str, ...] | None = None
    gripper_closed_below: float | None = None
    objects: Mapping[str, Mapping[str, Sequence[float]]] | None = None
    codec: ActionCodec | None = None
    labels: str = "auto"
    vlm: Any = None  # dr_core.llm.LLMClient
    episodes: tuple[int, ...] | None = None
    allow_no_gripper_change: bool = False
    stop_atol: float = 0.1
    stop_buffer: int = 4
    python: str | Path | None = None

    def __post_init__(self) -> None:
        if self.labels not in LABEL_MODES:
            raise LeRobotError(f"labels must be one of {', '.join(LABEL_MODES)}, got {self.labels!r}")
        if self.labels == "vlm" and self.vlm is None:
            raise LeRobotError(VLM_NEEDED)


@dataclass(frozen=True, kw_only=True)
class LeRobotImportReport:
    library: Path | None
    demos: tuple[Demo, ...] = ()
    problems: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    keys: FeatureKeys | None = None
    label_source: str = ""

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        lines = [f"imported {len(self.demos)} episodes" + (f" into {self.library}" if self.library else "")]
        if self.keys:
            lines.append(
                f"keys: state {self.keys.state}, gripper {self.keys.gripper}[{self.keys.gripper_index}], "
                f"cameras {', '.join(self.keys.cameras) or 'none'}"
            )
        if self.label_source:
            lines.append(f"labels: {self.label_source}")
        lines += [f"note: {n}" for n in self.notes]
        lines += [f"problem: {p}" for p in self.problems]
        return "\n".join(lines)


def load_object_positions(path: str | Path) -> dict[str, dict[str, list[float]]]:
    """Read ``{"<episode>" | "*": {"<object>": [x, y, z]}}``; errors name the bad entry."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise LeRobotError(f"cannot read object positions from {path}: {e}") from None
    if not isinstance(data, Mapping):
        raise LeRobotError(f"{path} must hold {{episode: {{object: [x, y, z]}}}}, got {type(data).__name__}")
    out: dict[str, dict[str, list[float]]] = {}
    for ep, objects in data.items():
        if str(ep) != "*" and not str(ep).isdigit():
            raise LeRobotError(f"{path}: key {ep!r} must be an episode index or '*'")
        if not isinstance(objects, Mapping):
            raise LeRobotError(f"{path}: episode {ep} must map object names to [x, y, z]")
        for name, xyz in objects.items():
            if not (isinstance(xyz, list) and len(xyz) == 3 and all(isinstance(v, int | float) for v in xyz)):
                raise LeRobotError(
                    f"{path}: episode {ep}, object {name!r} must be [x, y, z] in metres, got {xyz!r}"
                )
        out[str(ep)] = {str(k): [float(v) for v in xyz] for k, xyz in objects.items()}
    return out


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:60] or "task"


def _quat(state: np.ndarray, keys: FeatureKeys) -> tuple[float, ...]:
    pose = keys.pose
    if pose.orientation_kind == "quat_wxyz":
        return tuple(float(state[i]) for i in pose.orientation)
    if pose.orientation_kind == "rpy":
        from scipy.spatial.transform import Rotation

        xyzw = Rotation.from_euler(EULER_SEQ, [state[i] for i in pose.orientation]).as_quat()
        return (float(xyzw[3]), float(xyzw[0]), float(xyzw[1]), float(xyzw[2]))
    return DOWN


@dataclass
class _Reader:
    """The per-episode steps of an import (one bridge, one dataset)."""

    bridge: LeRobotBridge
    info: DatasetInfo
    keys: FeatureKeys
    config: LeRobotImportConfig
    sidecar: Mapping[str, Any] | None
    subtasks: list[str] | None
    codec: ActionCodec | None = None
    notes: list[str] = field(default_factory=list)

    def columns(self) -> list[str]:
        cols = [self.keys.state]
        if self.keys.gripper != self.keys.state:
            cols.append(self.keys.gripper)
        for extra in (KEYFRAME_KEY, DISCRETE_KEY, SUBTASK_KEY, "action"):
            if extra in self.info.features:
                cols.append(extra)
        return cols

    def table(self, episode: int, columns: list[str]) -> dict[str, np.ndarray]:
        path = self.bridge.scratch(f"table{episode}")
        self.bridge.request("read_episode", episode=episode, columns=columns, out=path)
        with np.load(path) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
        Path(path).unlink()
        return arrays

    def positions(self, episode: int) -> np.ndarray:
        state = self.table(episode, [self.keys.state])[self.keys.state]
        return np.asarray(state, dtype=float)[:, list(self.keys.pose.position)]

    def gripper_open(self, episode: int, values: np.ndarray, segmented: bool) -> np.ndarray:
        """Open per frame. Where the dataset gives the segmentation (``segmented``) a gripper
        that never changes is fine; for the paper's rule it means the wrong channel."""
        lo, hi = float(np.min(values)), float(np.max(values))
        given = self.config.gripper_closed_below
        check = not (segmented or self.config.allow_no_gripper_change)
        if hi - lo < 1e-6 and check:
            raise LeRobotError(
                f"episode {episode}: the gripper channel {self.keys.gripper}[{self.keys.gripper_index}] "
                f"never changes (always {lo:g}), so no Grasp or Release can be found; check --gripper-key, "
                "or pass "
                "--allow-no-gripper-change for a task that never opens or closes the gripper"
            )
        binary = bool(np.isin(values, (0.0, 1.0)).all())  # an open/closed flag, not a width
        threshold = given if given is not None else 0.5 if binary else (lo + hi) / 2
        opened = values >= threshold
        if check and (opened.all() or not opened.any()):
            raise LeRobotError(
                f"episode {episode}: the gripper channel {self.keys.gripper}[{self.keys.gripper_index}] "
                f"(values {lo:g}..{hi:g}) is on one side of --gripper-closed-below {threshold:g} throughout; "
                "give a threshold between its open and closed values"
            )
        return opened

    def keyframes(self, arrays: dict[str, np.ndarray], opened: np.ndarray, state: np.ndarray) -> list[int]:
        n = len(state)
        if KEYFRAME_KEY in arrays:
            return list(range(n))
        if SUBTASK_KEY in arrays and self.config.labels == "auto":
            sub = arrays[SUBTASK_KEY].reshape(-1)
            cuts = [i for i in range(1, n) if sub[i] != sub[i - 1]]
            return [0, *cuts, n - 1] if not cuts or cuts[-1] != n - 1 else [0, *cuts]
        moving = [
            i
            for i in range(state.shape[1])
            if not (self.keys.gripper == self.keys.state and i == self.keys.gripper_index)
        ]
        velocity = np.zeros((n, len(moving)))
        velocity[1:] = np.diff(state[:, moving], axis=0) * max(self.info.fps, 1)
        return [0, *discover_keyframes(opened, velocity, self.config.stop_atol, self.config.stop_buffer)]

    def demo(self, episode: int, meta: Mapping[str, Any]) -> tuple[Demo, list[str | None], list[str | None]]:
        """The episode as a demo (unlabelled), its subtask texts and label sources per segment."""
        arrays = self.table(episode, self.columns())
        state = np.asarray(arrays[self.keys.state], dtype=float)
        if state.ndim != 2 or len(state) == 0:
            raise LeRobotError(
                f"episode {episode}: the state {self.keys.state!r} has shape {list(state.shape)}, not (T, D)"
            )
        bad = np.argwhere(~np.isfinite(state))
        if len(bad):
            rows = sorted({int(b[0]) for b in bad})[:10]
            raise LeRobotError(f"episode {episode}: the state is not finite at frames {rows}")
        grip = np.asarray(arrays[self.keys.gripper], dtype=float).reshape(len(state), -1)[
            :, self.keys.gripper_index
        ]
        segmented = KEYFRAME_KEY in arrays or (SUBTASK_KEY in arrays and self.config.labels == "auto")
        opened = self.gripper_open(episode, grip, segmented)
        frames = self.keyframes(arrays, opened, state)
        if len(frames) < 2:
            raise LeRobotError(
                f"episode {episode} has {len(state)} frames and no segment; a demo needs at least two frames"
            )
        images = self.images(episode, frames)
        side = self._side(episode)
        scenes = self._scenes(episode, side, len(frames))
        dense = arrays[KEYFRAME_KEY].reshape(-1) if KEYFRAME_KEY in arrays else np.array(frames)
        discrete = arrays.get(DISCRETE_KEY) if side is not None else None
        kfs = []
        for j, f in enumerate(frames):
            pose = Pose(
                position=tuple(state[f, list(self.keys.pose.position)]), quat_wxyz=_quat(state[f], self.keys)
            )
            action = None
            if j > 0:
                if discrete is not None and "action" in arrays:
                    a = np.asarray(arrays["action"][frames[j - 1]], dtype=float)
                    action = Action(
                        position=tuple(a[:3]),
                        quat_wxyz=tuple(a[3:7]),
                        gripper_open=bool(a[7] >= 0.5),
                        discrete=discrete[frames[j - 1]],
                    )
                else:
                    action = self.codec.encode_action(pose.position, pose.quat_wxyz, bool(opened[f]))  # type: ignore[union-attr]
            kfs.append(
                Keyframe(
                    frame=int(dense[j]),
                    gripper_pose=pose,
                    gripper_open=bool(opened[f]),
                    joint_positions=tuple(float(state[f, i]) for i in self.keys.joints),
                    scene=scenes[j],
                    images={
                        cam: images[key][j]
                        for key, cam in ((k, self.keys.camera_name(k)) for k in self.keys.cameras)
                    },
                    action=action,
                )
            )
        texts: list[str | None] = [None] * (len(frames) - 1)
        if SUBTASK_KEY in arrays and self.subtasks is not None and self.config.labels == "auto":
            sub = arrays[SUBTASK_KEY].reshape(-1)
            for j in range(1, len(frames)):
                i = int(sub[frames[j - 1]])
                if not 0 <= i < len(self.subtasks):
                    raise LeRobotError(
                        f"episode {episode}: subtask_index {i} has no row in meta/subtasks.parquet "
                        f"({len(self.subtasks)} rows)"
                    )
                texts[j - 1] = self.subtasks[i]
        sources = list(side.get("label_sources", [])) if side is not None else []
        sources = sources if len(sources) == len(texts) else [None] * len(texts)
        instruction = (
            str(side["instruction"]) if side is not None else (meta.get("tasks") or ["(no task)"])[0]
        )
        demo = Demo(
            id=str(side["demo_id"]) if side is not None else f"{_slug(self.info.root.name)}-{episode:04d}",
            task=str(side["task"]) if side is not None else _slug(instruction),
            variation=int(side["variation"]) if side is not None else 0,
            instruction=instruction,
            keyframes=tuple(kfs),
        )
        return demo, texts, sources

    def images(self, episode: int, frames: list[int]) -> dict[str, np.ndarray]:
        if not self.keys.cameras:
            return {}
        path = self.bridge.scratch(f"frames{episode}")
        self.bridge.request(
            "read_frames", episode=episode, frames=frames, keys=list(self.keys.cameras), out=path
        )
        with np.load(path) as data:
            out = {k: np.asarray(data[k]) for k in data.files}
        Path(path).unlink()
        return out

    def _side(self, episode: int) -> Mapping[str, Any] | None:
        if self.sidecar is None:
            return None
        for e in self.sidecar.get("episodes", []):
            if int(e.get("episode_index", -1)) == episode:
                return e
        return None

    def _scenes(self, episode: int, side: Mapping[str, Any] | None, n: int) -> list[dict[str, ObjectState]]:
        if side is not None and len(side.get("scene", [])) == n:
            return [{k: ObjectState.from_dict(v) for k, v in s.items()} for s in side["scene"]]
        given = self.config.objects or {}
        first = given.get(str(episode), given.get("*", {}))
        return [{k: ObjectState(position=v) for k, v in first.items()}] + [{} for _ in range(n - 1)]


def _labels(
    demo: Demo,
    texts: list[str | None],
    sources: list[str | None],
    config: LeRobotImportConfig,
    objects: tuple[str, ...],
) -> tuple[Demo, str]:
    vocab, mode = default_vocabulary(), config.labels
    if mode == "none":
        return demo, "none (label them in the dashboard)"
    if mode == "auto" and any(t is not None for t in texts):
        labels = [
            None
            if t in (None, UNLABELLED)
            else SkillLabel.parse(t, vocab).with_provenance(s or "lerobot-subtasks")
            for t, s in zip(texts, sources, strict=True)
        ]
        return demo.with_labels(labels), "the dataset's subtask annotations"
    movable = tuple(objects)
    if mode == "vlm":
        # With no object positions, the names the VLM may use are the instruction's objects.
        names = objects or tuple(noun_phrases(demo.instruction))
        annotator = VLMAnnotator(config.vlm)
        result = annotate_demo(demo, annotator, names, object_names=names)
        return result.demo, f"proposed by {annotator.name} (review them in the dashboard)"
    result = RuleAnnotator(objects=objects, movable=movable).annotate(demo, movable)
    return result.demo, "proposed by the rule annotator (source 'rules'; review them in the dashboard)"


def _data_codec(reader: _Reader, episodes: list[int]) -> ActionCodec:
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for ep in episodes:
        p = reader.positions(ep)
        lo, hi = np.minimum(lo, p.min(axis=0)), np.maximum(hi, p.max(axis=0))
    lo, hi = lo - BOUNDS_MARGIN_M, hi + BOUNDS_MARGIN_M
    reader.notes.append(
        f"action codec: the data's end-effector box {np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()} "
        "(with a 5 cm margin), 100 voxels, 5 degrees; give --bounds-min/--bounds-max to choose another"
    )
    return ActionCodec(lo, hi)


def import_lerobot(
    root: str | Path,
    out: str | Path,
    config: LeRobotImportConfig | None = None,
    *,
    skip_bad: bool = False,
    progress: Callable[[int, int, str], None] | None = None,
    dry_run: bool = False,
) -> LeRobotImportReport:
    """Read the dataset at ``root`` into a new library at ``out`` (which must not exist).

    Any bad episode fails the import and writes nothing, unless ``skip_bad`` (then the
    others are imported and the bad ones listed).
    """
    from dr_core.data.store import LibraryMetadata

    config = config or LeRobotImportConfig()
    root, out = Path(root).absolute(), Path(out).absolute()  # the bridge runs in a folder of its own
    if out.exists() and not dry_run:
        raise LeRobotError(f"{out} already exists; give a new folder for the library")
    info = read_info(root)
    keys = choose_keys(
        info, state_key=config.state_key, gripper_key=config.gripper_key, image_keys=config.image_keys
    )
    sidecar = None
    if (root / SIDECAR).is_file():
        try:
            sidecar = json.loads((root / SIDECAR).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise LeRobotError(f"{root / SIDECAR} is not readable JSON ({e})") from None
    problems: list[str] = []
    demos: list[Demo] = []
    label_source = ""
    with LeRobotBridge(config.python) as bridge:
        opened = bridge.request("open_read", root=str(root), repo_id=f"local/{root.name}")
        all_eps = [e["index"] for e in opened["episodes"]]
        wanted = list(config.episodes) if config.episodes is not None else all_eps
        unknown = [e for e in wanted if e not in all_eps]
        if unknown:
            raise LeRobotError(f"episodes {unknown} are not in the dataset; it has 0..{len(all_eps) - 1}")
        reader = _Reader(
            bridge=bridge, info=info, keys=keys, config=config, sidecar=sidecar, subtasks=opened["subtasks"]
        )
        library_meta = LibraryMetadata.from_dict(sidecar["library"]) if sidecar else None
        if config.codec is not None:
            reader.codec = config.codec
        elif library_meta is not None:
            reader.codec = library_meta.codec()
        else:
            reader.codec = _data_codec(reader, wanted)
        by_index = {e["index"]: e for e in opened["episodes"]}
        objects_of: dict[str, tuple[str, ...]] = {}
        for n, ep in enumerate(wanted):
            if progress:
                progress(n, len(wanted), f"episode {ep}")
            try:
                demo, texts, sources = reader.demo(ep, by_index[ep])
                names = tuple(sorted(demo.keyframes[0].scene))
                if library_meta is not None and demo.task in library_meta.tasks:
                    names = library_meta.tasks[demo.task].movable_objects or names
                demo, label_source = _labels(demo, texts, sources, config, names)
                demos.append(demo)
                objects_of.setdefault(demo.task, names)
            except DRError as e:
                problems.append(str(e))
                if not skip_bad:
                    break
    report = LeRobotImportReport(
        library=None,
        demos=tuple(demos),
        problems=tuple(problems),
        keys=keys,
        notes=tuple(reader.notes),
        label_source=label_source,
    )
    if problems and not skip_bad:
        return replace(report, demos=())
    if not demos:
        return replace(report, problems=report.problems or ("no episodes to import",))
    if dry_run:
        return report
    meta = library_meta or _new_metadata(demos, objects_of, keys, reader.codec, root, info)
    _write_library(out, meta, demos, root)
    return replace(report, library=out)


def _new_metadata(
    demos: Sequence[Demo],
    objects_of: Mapping[str, tuple[str, ...]],
    keys: FeatureKeys,
    codec: ActionCodec,
    root: Path,
    info: DatasetInfo,
) -> Any:
    """The metadata of a library imported from a dataset this package did not write: each
    task's objects are those its labels and positions name, its movable ones those grasped."""
    from dr_core.data.store import LibraryMetadata, TaskMeta

    tasks: dict[str, TaskMeta] = {}
    for d in demos:
        if d.task not in tasks:
            named = sorted(
                {n for lab in d.skills if lab for n in lab.objects} | set(objects_of.get(d.task, ()))
            )
            grasped = sorted({lab.objects[0] for lab in d.skills if lab and lab.verb == "Grasp"})
            tasks[d.task] = TaskMeta(
                name=d.task, objects=tuple(named), movable_objects=tuple(grasped), description=d.instruction
            )
    first = demos[0].keyframes[0].images
    size = next((tuple(int(v) for v in np.asarray(img).shape[1::-1]) for img in first.values()), (128, 128))
    return LibraryMetadata.for_codec(
        codec,
        suite=SUITE,
        tasks=tasks,
        cameras=tuple(keys.camera_name(k) for k in keys.cameras),
        image_size=size,
        builder={"command": "dr import-lerobot", "source": str(root), "fps": info.fps},
    )


def _write_library(out: Path, meta: Any, demos: Sequence[Demo], root: Path) -> None:
    """Write the library whole into a temporary folder, then rename it to ``out``."""
    from dr_core.data.store import LibraryStore

    tmp = out.parent / f".{out.name}.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with LibraryStore.create(tmp, meta) as store:
            for d in demos:
                store.add_demo(d, extra={"source": "lerobot", "dataset": str(root)})
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
