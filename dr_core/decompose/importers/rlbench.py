"""Import RLBench / AGNOSTOS demo folders into Demo records, without CoppeliaSim.

Layout read (RLBench's dataset generator)::

    <root>/<task>/all_variations/episodes/episode<N>/     (or .../variation<V>/episodes/...)
        low_dim_obs.pkl            a pickled rlbench.demo.Demo (list of Observation)
        variation_descriptions.pkl list of instructions
        variation_number.pkl       int
        <cam>_rgb/<i>.png  <cam>_depth/<i>.png  <cam>_mask/<i>.png

Pickles are read with :mod:`dr_core.decompose.importers.rlbench_pickle` (a restricted unpickler). Keyframes
come from :func:`dr_core.decompose.keyframes.discover_keyframes`; each segment's action is the gripper pose
and state at its keyframe, encoded with the RLBench-bounds :class:`~dr_core.actions.ActionCodec`.
Object positions are the mean world point of each named object's mask pixels over the cameras
(depth + intrinsics + extrinsics from ``misc``). Quaternions are converted from RLBench's xyzw.

Mask ids are CoppeliaSim handles; RLBench's files do not name them. Names come from a user map
(``{"<id>": "name"}`` or ``{"<task>": {"<id>": "name"}}``), else from a name map in ``misc``
(keys in :data:`MISC_NAME_KEYS`, written by some forks), else objects are called ``object_<id>``
(with a warning in the report) so they can be renamed at annotation time.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from dr_core.actions import ActionCodec, quat_xyzw_to_wxyz
from dr_core.data.records import Demo, ImageRef, Keyframe, ObjectState, Pose
from dr_core.decompose.importers.exceptions import RLBenchImportError, UnsafePickleError
from dr_core.decompose.importers.rlbench_images import decode_depth_png, decode_mask_png, object_positions
from dr_core.decompose.importers.rlbench_pickle import RLBenchDemo, RLBenchObservation, brief, safe_load
from dr_core.decompose.keyframes import discover_keyframes

CAMERAS = ("left_shoulder", "right_shoulder", "overhead", "wrist", "front")
LOW_DIM_PICKLE = "low_dim_obs.pkl"
DESCRIPTIONS_PICKLE = "variation_descriptions.pkl"
VARIATION_PICKLE = "variation_number.pkl"
MISC_NAME_KEYS = ("object_names", "mask_id_to_name", "handle_to_name", "mask_names")
_EPISODE_RE = re.compile(r"^episode(\d+)$")
_VARIATION_RE = re.compile(r"^variation(\d+)$")
_DT = 0.05  # RLBench's control period; used only to difference joint positions into velocities
MAX_IMAGE_PIXELS = 4096 * 4096  # RLBench renders 128x128 .. 512x512; larger PNGs are refused
MAX_VECTOR = 1_000_000  # values in one low-dim attribute (poses have 7, joints ~7)

ObjectNames = Mapping[int, str] | Mapping[str, Mapping[int, str]]


@dataclass(frozen=True, kw_only=True)
class RLBenchImportConfig:
    """How to turn RLBench episodes into demos.

    Args:
        image_cameras: cameras whose RGB image is kept on every keyframe.
        position_cameras: cameras whose depth + mask give object positions (None: all found).
        object_names: mask id -> name, flat or per task (see the module docstring).
        min_object_pixels: a camera contributes an object only with at least this many pixels.
        scene_at_every_keyframe: compute object positions on every keyframe (else only o_0).
        codec: the discrete action format (default: RLBench bounds, 100 voxels, 5 degrees).
        stop_atol, stop_buffer: keyframe discovery settings (see dr_core.decompose.keyframes).
    """

    image_cameras: tuple[str, ...] = ("front",)
    position_cameras: tuple[str, ...] | None = None
    object_names: ObjectNames | None = None
    min_object_pixels: int = 5
    scene_at_every_keyframe: bool = True
    codec: ActionCodec = field(default_factory=ActionCodec.rlbench)
    stop_atol: float = 0.1
    stop_buffer: int = 4

    def __post_init__(self) -> None:
        object.__setattr__(self, "image_cameras", tuple(self.image_cameras))
        if self.position_cameras is not None:
            object.__setattr__(self, "position_cameras", tuple(self.position_cameras))
        if self.min_object_pixels < 1:
            raise RLBenchImportError(f"min_object_pixels must be >= 1, got {self.min_object_pixels}")

    def names_for(self, task: str) -> dict[int, str] | None:
        """The user's id -> name map for ``task`` (None when the user gave none for it)."""
        m = self.object_names
        if not m:
            return None
        if all(isinstance(v, Mapping) for v in m.values()):
            per_task = m.get(task)  # type: ignore[call-overload]
            return _int_keys(per_task) if per_task else None
        return _int_keys(m)


def _int_keys(m: Mapping[Any, Any]) -> dict[int, str]:
    out = {}
    for k, v in m.items():
        try:
            out[int(k)] = str(v)
        except (TypeError, ValueError):
            raise RLBenchImportError(f"object name map keys must be integer mask ids, got {k!r}") from None
    return out


def load_object_names(path: str | Path) -> ObjectNames:
    """Read an id -> name map from JSON: ``{"83": "red_block"}`` or ``{"stack_blocks": {...}}``."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RLBenchImportError(f"object name file not found: {path}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RLBenchImportError(f"{path} is not JSON: {e}") from None
    if not isinstance(data, dict):
        raise RLBenchImportError(f'{path}: expected {{"<mask id>": "name"}} or {{"<task>": {{...}}}}')
    if all(isinstance(v, dict) for v in data.values()):
        return {t: _int_keys(v) for t, v in data.items()}
    return _int_keys(data)


# -- finding episodes ------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class EpisodeRef:
    """One episode folder and what its path says about it."""

    path: Path
    task: str
    episode: int
    variation: int | None = None  # from a variation<V> folder; variation_number.pkl wins
    root: Path | None = None  # the dataset folder (resolved); files must stay inside it


def _describe(path: Path) -> EpisodeRef:
    m = _EPISODE_RE.match(path.name)
    episode = int(m.group(1)) if m else 0
    parts = path.parts
    variation = None
    task = path.parent.name
    # .../<task>/{all_variations|variation<V>}/episodes/episode<N>
    if len(parts) >= 4 and path.parent.name == "episodes":
        group = parts[-3]
        task = parts[-4]
        vm = _VARIATION_RE.match(group)
        if vm:
            variation = int(vm.group(1))
        elif group != "all_variations":
            task = group
    return EpisodeRef(path=path, task=task, episode=episode, variation=variation)


def find_episodes(root: str | Path, tasks: Iterable[str] | None = None) -> list[EpisodeRef]:
    """Every ``episode<N>`` folder under ``root`` (a dataset, task, episodes or episode folder).

    Args:
        tasks: keep only these task names; an unknown one raises, listing the tasks found.
    """
    root = Path(root)
    if not root.exists():
        raise RLBenchImportError(f"RLBench dataset path not found: {root}")
    if not root.is_dir():
        raise RLBenchImportError(f"{root} is not a folder; give an RLBench dataset, task or episode folder")
    if _EPISODE_RE.match(root.name):
        candidates = [root]
    else:
        candidates = [p for p in root.rglob("episode*") if p.is_dir() and _EPISODE_RE.match(p.name)]
    base = root.resolve()

    def ref_for(p: Path) -> EpisodeRef:
        # A symlinked episode that leaves the dataset keeps its own path (and is refused at
        # import); the others are named by their real path.
        real = p.resolve()
        ref = _describe(real if real.is_relative_to(base) else p.absolute())
        return replace(ref, root=base)

    refs = sorted((ref_for(p) for p in candidates), key=lambda r: (r.task, r.variation or 0, r.episode))
    if tasks is not None:
        wanted = list(tasks)
        found = sorted({r.task for r in refs})
        unknown = [t for t in wanted if t not in found]
        if unknown:
            raise RLBenchImportError(
                f"no episodes for task(s) {', '.join(unknown)} under {root}; tasks found: "
                f"{', '.join(found) or 'none'}"
            )
        refs = [r for r in refs if r.task in wanted]
    return refs


# -- per-frame image access (folders on disk, or a live RLBench observation) ------------------
class FrameImages(Protocol):
    """Image access for one episode, by camera and dense frame index."""

    def cameras(self) -> tuple[str, ...]: ...

    def rgb_ref(self, camera: str, frame: int) -> ImageRef | None: ...

    def depth_and_mask(
        self, camera: str, frame: int, misc: Mapping[str, Any]
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """(depth in metres, mask ids), or None when the camera has no depth or mask."""
        ...


def inside_dataset(path: Path, root: Path | None) -> Path:
    """``path`` with symlinks resolved, refused when that leaves the dataset folder ``root``."""
    real = Path(path).resolve()
    if root is not None and not real.is_relative_to(root):
        raise RLBenchImportError(
            f"{path} leads to {real}, outside the dataset {root} (a symlink?); files outside the "
            "dataset are refused"
        )
    return real


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise RLBenchImportError(f"missing image {path}")
    try:
        with Image.open(path) as im:
            # The header gives the size: refuse a decompression bomb before decoding it.
            if im.width * im.height > MAX_IMAGE_PIXELS:
                raise RLBenchImportError(
                    f"image {path} is {im.width}x{im.height}; at most {MAX_IMAGE_PIXELS} pixels are read"
                )
            return np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as e:
        raise RLBenchImportError(f"corrupt image {path}: {str(e)[:200]}") from None


def camera_near_far(misc: Mapping[str, Any], camera: str) -> tuple[float, float] | None:
    near, far = misc.get(f"{camera}_camera_near"), misc.get(f"{camera}_camera_far")
    return None if near is None or far is None else (float(near), float(far))


class EpisodeFolderImages:
    """:class:`FrameImages` over an episode folder's ``<cam>_{rgb,depth,mask}/<i>.png`` files."""

    def __init__(self, path: Path, root: Path | None = None):
        self.path = Path(path)
        self.root = root
        names = {p.name for p in self.path.iterdir() if p.is_dir()}
        found = {n.rsplit("_", 1)[0] for n in names if n.rsplit("_", 1)[-1] in ("rgb", "depth", "mask")}
        known = [c for c in CAMERAS if c in found]
        self._cameras = tuple(known + sorted(found - set(known)))
        self._dirs = names

    def cameras(self) -> tuple[str, ...]:
        return self._cameras

    def _file(self, camera: str, kind: str, frame: int) -> Path | None:
        if f"{camera}_{kind}" not in self._dirs:
            return None
        p = self.path / f"{camera}_{kind}" / f"{frame}.png"
        return inside_dataset(p, self.root) if p.exists() else p

    def rgb_ref(self, camera: str, frame: int) -> ImageRef | None:
        p = self._file(camera, "rgb", frame)
        if p is None:
            return None
        if not p.is_file():
            raise RLBenchImportError(f"missing image {p}")
        return p

    def depth_and_mask(
        self, camera: str, frame: int, misc: Mapping[str, Any]
    ) -> tuple[np.ndarray, np.ndarray] | None:
        dp, mp = self._file(camera, "depth", frame), self._file(camera, "mask", frame)
        if dp is None or mp is None:
            return None
        nf = camera_near_far(misc, camera)
        if nf is None:
            raise RLBenchImportError(
                f"misc lacks {camera}_camera_near/_far needed to read {dp}; was it written by RLBench >= 1.1?"
            )
        return decode_depth_png(_read_png(dp), *nf), decode_mask_png(_read_png(mp))


# -- observations -> Demo ---------------------------------------------------------------------
def numbers(value: Any, what: str, max_values: int = MAX_VECTOR) -> np.ndarray:
    """A float array from an untrusted number, array or (nested) list, checked before numpy
    converts it: numpy would walk a small self-sharing list of lists for ever."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf" or value.size > max_values:
            raise RLBenchImportError(
                f"{what} must be a numeric array of at most {max_values} values, got {brief(value)}"
            )
        return value.astype(float)
    if isinstance(value, int | float | np.number | np.bool_):
        return np.asarray(float(value))
    if isinstance(value, list | tuple):
        seen, stack = 0, [(value, 0)]
        while stack:
            v, depth = stack.pop()
            if isinstance(v, list | tuple):
                seen += len(v)
                if depth > 3 or seen > max_values:
                    raise RLBenchImportError(f"{what} must be a small list of numbers, got {brief(value)}")
                stack.extend((x, depth + 1) for x in v)
            elif not isinstance(v, int | float | np.number | np.bool_):
                raise RLBenchImportError(f"{what} must hold numbers only, got {brief(value)}")
        try:
            return np.asarray(value, dtype=float)
        except (ValueError, TypeError):
            raise RLBenchImportError(
                f"{what} must be a rectangular list of numbers, got {brief(value)}"
            ) from None
    raise RLBenchImportError(f"{what} must be numbers, got {type(value).__name__}")


def _array(obs: Any, name: str, frame: int, length: int | None = None) -> np.ndarray:
    value = getattr(obs, name, None)
    if value is None:
        raise RLBenchImportError(f"frame {frame} has no {name}")
    a = numbers(value, f"frame {frame}: {name}").reshape(-1)
    if length is not None and a.shape != (length,):
        raise RLBenchImportError(f"frame {frame}: {name} must have {length} values, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        raise RLBenchImportError(f"frame {frame}: {name} is not finite: {brief(a.tolist())}")
    return a


def misc_object_names(misc: Mapping[str, Any] | None) -> dict[int, str] | None:
    """An id -> name map stored in ``misc`` under one of :data:`MISC_NAME_KEYS`, if any."""
    for key in MISC_NAME_KEYS:
        m = (misc or {}).get(key)
        if isinstance(m, Mapping) and m:
            try:
                if all(isinstance(v, str) for v in m.values()):
                    return {int(k): v for k, v in m.items()}
                return {int(v): str(k) for k, v in m.items()}  # name -> handle
            except (TypeError, ValueError):
                continue
    return None


def pose_from_rlbench(gripper_pose: Sequence[float]) -> Pose:
    """RLBench's ``[x, y, z, qx, qy, qz, qw]`` -> :class:`Pose` (quat_wxyz)."""
    p = np.asarray(gripper_pose, dtype=float).reshape(-1)
    if p.shape != (7,):
        raise RLBenchImportError(f"gripper_pose must be [x, y, z, qx, qy, qz, qw], got {brief(p.tolist())}")
    return Pose(position=tuple(p[:3]), quat_wxyz=quat_xyzw_to_wxyz(p[3:]))


def scene_at(
    obs: Any,
    frame: int,
    images: FrameImages,
    cameras: Sequence[str],
    names: Mapping[int, str] | None,
    min_pixels: int,
    warnings: list[str],
) -> dict[str, ObjectState]:
    """Named object positions at one frame, pooled over ``cameras``."""
    misc = getattr(obs, "misc", None) or {}
    if not isinstance(misc, dict):
        raise RLBenchImportError(f"frame {frame}: misc must be a dict, got {type(misc).__name__}")
    views = []
    for cam in cameras:
        k, t = misc.get(f"{cam}_camera_intrinsics"), misc.get(f"{cam}_camera_extrinsics")
        dm = images.depth_and_mask(cam, frame, misc)
        if dm is None:
            continue
        if k is None or t is None:
            warnings.append(f"frame {frame}: misc lacks {cam}_camera_intrinsics/extrinsics; camera skipped")
            continue
        views.append(
            (
                dm[0],
                dm[1],
                numbers(k, f"{cam}_camera_intrinsics", 9),
                numbers(t, f"{cam}_camera_extrinsics", 16),
            )
        )
    if not views:
        return {}
    id_names = names
    if id_names is None:
        ids = np.unique(np.concatenate([np.unique(v[1]) for v in views]))
        id_names = {int(i): f"object_{int(i)}" for i in ids}
    positions = object_positions(views, id_names, min_pixels)
    return {n: ObjectState(position=p) for n, p in positions.items()}


def demo_from_observations(
    observations: Sequence[Any],
    images: FrameImages,
    *,
    demo_id: str,
    task: str,
    variation: int,
    instruction: str,
    config: RLBenchImportConfig,
) -> tuple[Demo, list[str]]:
    """Turn RLBench observations (one episode) into a :class:`Demo`; returns (demo, warnings)."""
    warnings: list[str] = []
    n = len(observations)
    if n < 2:
        raise RLBenchImportError(f"an episode needs at least 2 frames, got {n}")
    gripper = np.array([float(_array(o, "gripper_open", i, 1)[0]) for i, o in enumerate(observations)])
    try:
        vel = np.stack([_array(o, "joint_velocities", i) for i, o in enumerate(observations)])
    except RLBenchImportError:
        pos = np.stack([_array(o, "joint_positions", i) for i, o in enumerate(observations)])
        vel = np.vstack([np.zeros((1, pos.shape[1])), np.diff(pos, axis=0) / _DT])
        warnings.append("no joint_velocities in low_dim_obs.pkl; differenced joint_positions instead")
    frames = [0] + discover_keyframes(gripper, vel, config.stop_atol, config.stop_buffer)

    cams = images.cameras()
    pos_cams = [c for c in (config.position_cameras or cams) if c in cams]
    missing_img = [c for c in config.image_cameras if c not in cams]
    if missing_img:
        warnings.append(
            f"no images for camera(s) {', '.join(missing_img)}; found: {', '.join(cams) or 'none'}"
        )
    misc0 = getattr(observations[0], "misc", None) or {}
    if not isinstance(misc0, dict):
        raise RLBenchImportError(f"frame 0: misc must be a dict, got {type(misc0).__name__}")
    names = config.names_for(task) or misc_object_names(misc0)
    if names is None and pos_cams:
        warnings.append(
            "no mask id -> name map (give --object-names); objects are named object_<id> "
            "and include robot and table shapes"
        )

    keyframes = []
    for f in frames:
        obs = observations[f]
        pose = pose_from_rlbench(_array(obs, "gripper_pose", f, 7))
        is_open = bool(gripper[f] > 0.5)
        jp = getattr(obs, "joint_positions", None)
        scene = {}
        if f == 0 or config.scene_at_every_keyframe:
            scene = scene_at(obs, f, images, pos_cams, names, config.min_object_pixels, warnings)
        imgs = {c: r for c in config.image_cameras if c in cams and (r := images.rgb_ref(c, f)) is not None}
        action = None if f == 0 else config.codec.encode_action(pose.position, pose.quat_wxyz, is_open)
        keyframes.append(
            Keyframe(
                frame=f,
                gripper_pose=pose,
                gripper_open=is_open,
                joint_positions=()
                if jp is None
                else tuple(numbers(jp, f"frame {f}: joint_positions").reshape(-1)),
                scene=scene,
                images=imgs,
                action=action,
            )
        )
    if not keyframes[0].scene and pos_cams:
        warnings.append("no object positions at frame 0 (no named object seen by a depth + mask camera)")
    demo = Demo(
        id=demo_id, task=task, variation=variation, instruction=instruction, keyframes=tuple(keyframes)
    )
    return demo, warnings


def demo_id_for(task: str, variation: int, episode: int) -> str:
    return f"rlbench-{task}-var{variation}-ep{episode}"


def _load_pickle(path: Path, what: str, root: Path | None = None) -> Any:
    if not path.is_file():
        raise RLBenchImportError(f"missing {what} {path}")
    real = inside_dataset(path, root)
    try:
        return safe_load(real)
    except UnsafePickleError as e:
        raise UnsafePickleError(f"{what} {path}: {e}") from None
    except RLBenchImportError as e:
        raise RLBenchImportError(f"corrupt {what} {path}: {e}") from None
    except MemoryError:
        raise
    except Exception as e:  # corrupt pickles raise anything from EOFError to IndexError
        raise RLBenchImportError(f"corrupt {what} {path}: {type(e).__name__}: {str(e)[:200]}") from None


def import_episode(ref: EpisodeRef, config: RLBenchImportConfig | None = None) -> tuple[Demo, list[str]]:
    """Read one episode folder into a :class:`Demo` in this process; returns (demo, warnings).

    For untrusted data use :func:`import_rlbench`, which runs this in a limited child process.
    """
    config = config or RLBenchImportConfig()
    root = ref.root if ref.root is not None else Path(ref.path).resolve()
    inside_dataset(ref.path, root)
    low_dim = _load_pickle(ref.path / LOW_DIM_PICKLE, "low-dim pickle", root)
    if not isinstance(low_dim, RLBenchDemo | list | tuple):
        raise RLBenchImportError(
            f"{ref.path / LOW_DIM_PICKLE} holds a {type(low_dim).__name__}, expected an RLBench Demo"
        )
    if isinstance(low_dim, RLBenchDemo):
        obs_list = low_dim.__dict__.get("_observations")
        if not isinstance(obs_list, list | tuple):
            raise RLBenchImportError(
                f"{ref.path / LOW_DIM_PICKLE}: the Demo's observations must be a list, got {brief(obs_list)}"
            )
        observations = list(obs_list)
    else:
        observations = list(low_dim)
    if not all(isinstance(o, RLBenchObservation) for o in observations):
        raise RLBenchImportError(f"{ref.path / LOW_DIM_PICKLE} must hold RLBench Observations only")
    descriptions = _load_pickle(ref.path / DESCRIPTIONS_PICKLE, "descriptions pickle", root)
    if (
        not isinstance(descriptions, list | tuple)
        or not descriptions
        or not all(isinstance(d, str) for d in descriptions)
    ):
        raise RLBenchImportError(
            f"{ref.path / DESCRIPTIONS_PICKLE} must hold a non-empty list of strings, "
            f"got {brief(descriptions)}"
        )
    warnings: list[str] = []
    vpath = ref.path / VARIATION_PICKLE
    if vpath.is_file():
        variation = _load_pickle(vpath, "variation pickle", root)
        if isinstance(variation, np.integer):
            variation = int(variation)
        if not isinstance(variation, int) or isinstance(variation, bool) or not 0 <= variation < 10**6:
            raise RLBenchImportError(
                f"{vpath} must hold a variation number 0..999999, got {brief(variation)}"
            )
    else:
        variation = ref.variation if ref.variation is not None else 0
        warnings.append(f"no {VARIATION_PICKLE}; variation {variation} taken from the folder name")
    demo, more = demo_from_observations(
        observations,
        EpisodeFolderImages(ref.path, root),
        demo_id=demo_id_for(ref.task, variation, ref.episode),
        task=ref.task,
        variation=variation,
        instruction=descriptions[0],
        config=config,
    )
    return demo, warnings + more


# -- writing into a library -------------------------------------------------------------------
SUITE = "rlbench"


def _in_memory_images(demo: Demo) -> Demo:
    """Read each keyframe's source PNGs into memory so the store copies them into the library."""
    kfs = []
    for kf in demo.keyframes:
        imgs = {
            c: (_read_png(r) if isinstance(r, Path) else np.asarray(r, dtype=np.uint8))
            for c, r in kf.images.items()
        }
        kfs.append(replace(kf, images=imgs))
    return replace(demo, keyframes=tuple(kfs))


def task_metadata(demos: Sequence[Demo]) -> dict[str, Any]:
    """A :class:`~dr_core.data.store.TaskMeta` per task of ``demos`` (split and level from AGNOSTOS).

    RLBench does not say which objects are movable; every named object is listed as movable so
    skill validation accepts Grasp/Release on any of them (edit the library metadata to narrow it).
    """
    from dr_core.data.store import TaskMeta
    from dr_core.envs.agnostos import agnostos_split
    from dr_core.envs.exceptions import UnknownTaskError

    by_task: dict[str, list[Demo]] = {}
    for d in demos:
        by_task.setdefault(d.task, []).append(d)
    out = {}
    for task, ds in sorted(by_task.items()):
        names = sorted({n for d in ds for kf in d.keyframes for n in kf.scene})
        try:
            split, level = agnostos_split(task)
        except UnknownTaskError:
            split, level = "seen", None
        out[task] = TaskMeta(
            name=task,
            objects=tuple(names),
            movable_objects=tuple(names),
            split=split,
            level=level,
            variation_count=max(d.variation for d in ds) + 1,
            description=ds[0].instruction,
        )
    return out


def save_to_library(
    demos: Sequence[Demo],
    out_dir: str | Path,
    config: RLBenchImportConfig | None = None,
    source: str | Path | None = None,
) -> Path:
    """Write imported demos into the library store at ``out_dir`` (created if missing).

    Images are copied into the library. A demo already there with the same id is replaced, so
    re-running an import is safe; importing into a library with another action codec is refused.
    Returns the library directory.
    """
    from dr_core.data.store import DB_NAME, LibraryMetadata, LibraryStore
    from dr_core.exceptions import LibraryError

    config = config or RLBenchImportConfig()
    codec = config.codec
    out_dir = Path(out_dir)
    tasks = task_metadata(demos)
    first = next((img for d in demos[:1] for img in d.keyframes[0].images.values()), None)
    if first is not None:
        h, w = (_read_png(first) if isinstance(first, Path) else np.asarray(first)).shape[:2]
        image_size = (int(w), int(h))
    else:
        image_size = (128, 128)
    if (out_dir / DB_NAME).is_file():
        store = LibraryStore.open(out_dir)
        meta = store.metadata
        if (meta.bounds_min, meta.bounds_max, meta.voxels, meta.rot_step_deg) != (
            tuple(codec.bounds_min.tolist()),
            tuple(codec.bounds_max.tolist()),
            codec.voxels,
            codec.rot_step_deg,
        ):
            store.close()
            raise LibraryError(
                f"the library at {out_dir} uses codec bounds {meta.bounds_min}..{meta.bounds_max}, "
                f"{meta.voxels} voxels, {meta.rot_step_deg} deg; this import uses {codec!r}. "
                "Import into a new library directory."
            )
        store.update_metadata(meta.with_tasks(tasks))
    else:
        meta = LibraryMetadata.for_codec(
            codec,
            suite=SUITE,
            tasks=tasks,
            cameras=config.image_cameras,
            image_size=image_size,
            builder={"command": "dr import-rlbench", "source": str(source) if source else None},
        )
        store = LibraryStore.create(out_dir, meta)
    with store:
        for demo in demos:
            store.add_demo(_in_memory_images(demo), extra={"source": "rlbench"}, overwrite=True)
    return out_dir
