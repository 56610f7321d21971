"""What a LeRobot dataset folder holds, read from ``meta/info.json``, and which of its
features are the state, the end-effector pose, the gripper and the cameras.

Keys are guessed from the feature names, and every guess can be given explicitly; a key that
is not there is refused with the keys that are.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dr_core.data.lerobot.client import LeRobotError

READ_VERSIONS = ("v2.1", "v3.0")  # v2.1 through lerobot's converter, on a temporary copy
WRITE_VERSION = "v3.0"
# What this package itself writes next to lerobot's files: the demo ids, task names, object
# positions and the action codec, so an exported library imports back exactly.
SIDECAR = "meta/decompose_recompose.json"
KEYFRAME_KEY = "dr.keyframe_frame"
DISCRETE_KEY = "action.discrete"
SUBTASK_KEY = "subtask_index"
UNLABELLED = "unlabelled"  # the subtask of a segment with no skill label

_POSITION_NAMES = (("x", "y", "z"), ("eef_x", "eef_y", "eef_z"), ("ee_x", "ee_y", "ee_z"))
_QUAT_NAMES = (("qw", "qx", "qy", "qz"), ("eef_qw", "eef_qx", "eef_qy", "eef_qz"))
_RPY_NAMES = (("roll", "pitch", "yaw"), ("rx", "ry", "rz"), ("eef_roll", "eef_pitch", "eef_yaw"))


@dataclass(frozen=True, kw_only=True)
class DatasetInfo:
    root: Path
    version: str
    fps: int
    features: Mapping[str, Mapping[str, Any]]
    total_episodes: int
    robot_type: str | None

    def names(self, key: str) -> list[str]:
        """The per-element names of a vector feature ([] when it has none)."""
        names = self.features[key].get("names")
        if isinstance(names, Mapping):  # older datasets: {"motors": [...]}
            names = next(iter(names.values()), None)
        return [str(n) for n in names] if isinstance(names, Sequence) and not isinstance(names, str) else []

    def shape(self, key: str) -> tuple[int, ...]:
        return tuple(int(v) for v in self.features[key].get("shape", ()))

    def dtype(self, key: str) -> str:
        return str(self.features[key].get("dtype", "?"))

    @property
    def camera_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") in ("video", "image")]


def read_info(root: str | Path) -> DatasetInfo:
    """``meta/info.json`` of the dataset at ``root``, with its version checked."""
    root = Path(root)
    path = root / "meta" / "info.json"
    if not root.is_dir():
        raise LeRobotError(
            f"{root} is not a folder; give the root of a LeRobot dataset (it holds meta/info.json)"
        )
    if not path.is_file():
        raise LeRobotError(
            f"{root} is not a LeRobot dataset: it has no meta/info.json "
            "(a LeRobot dataset holds meta/info.json, data/ and videos/)"
        )
    try:
        info = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LeRobotError(f"{path} is not readable JSON ({e})") from None
    if not isinstance(info, Mapping):
        raise LeRobotError(f"{path} must hold a JSON object, got {type(info).__name__}")
    version = str(info.get("codebase_version", "?"))
    if version not in READ_VERSIONS:
        newer = _version_tuple(version) > _version_tuple(READ_VERSIONS[-1])
        why = "a newer format than this release reads" if newer else "an older format"
        hint = (
            "; convert it to v2.1 with an older lerobot first" if version.startswith(("v1.", "v2.0")) else ""
        )
        raise LeRobotError(
            f"{root} is a LeRobot dataset of format {version}, {why}; "
            f"this importer reads format {', '.join(READ_VERSIONS)} (lerobot 0.4.4){hint}"
        )
    features = info.get("features")
    if not isinstance(features, Mapping) or not features:
        raise LeRobotError(f"{path} has no features table; a LeRobot info.json lists its features")
    return DatasetInfo(
        root=root,
        version=version,
        fps=int(info.get("fps", 0) or 0),
        features={str(k): dict(v) for k, v in features.items()},
        total_episodes=int(info.get("total_episodes", 0) or 0),
        robot_type=info.get("robot_type"),
    )


def _version_tuple(version: str) -> tuple[int, ...]:
    try:
        return tuple(int(p) for p in version.lstrip("v").split("."))
    except ValueError:
        return (0,)


@dataclass(frozen=True, kw_only=True)
class PoseFields:
    """Where the end-effector pose lies in the state vector: indices of x, y, z and of the
    orientation (a ``quat_wxyz`` or roll, pitch, yaw in radians)."""

    position: tuple[int, int, int]
    orientation: tuple[int, ...] = ()
    orientation_kind: str = "none"  # "quat_wxyz", "rpy" or "none" (pointing down)


@dataclass(frozen=True, kw_only=True)
class FeatureKeys:
    """Which features the importer reads."""

    state: str
    pose: PoseFields
    gripper: str  # a feature key
    gripper_index: int  # the element of that feature
    cameras: tuple[str, ...]  # feature keys of the kept camera images
    joints: tuple[int, ...] = ()  # state indices kept as joint positions

    def camera_name(self, key: str) -> str:
        """``observation.images.front`` -> ``front``."""
        return key.removeprefix("observation.images.").removeprefix("observation.image.") or key


def choose_keys(
    info: DatasetInfo,
    *,
    state_key: str | None = None,
    gripper_key: str | None = None,
    image_keys: Sequence[str] | None = None,
) -> FeatureKeys:
    """Guess the state, pose, gripper and camera keys from the feature names; explicit ones win.

    ``gripper_key`` is a feature key, or ``KEY[INDEX]`` / ``KEY:NAME`` for one element of a
    vector feature.
    """
    vectors = sorted(
        k for k, f in info.features.items() if f.get("dtype") not in ("video", "image", "string")
    )
    state = state_key or ("observation.state" if "observation.state" in info.features else None)
    if state is None:
        raise LeRobotError(
            f"no state feature found (looked for observation.state); give --state-key, one of {vectors}"
        )
    _check_vector(info, state, "--state-key", vectors)
    names = [n.lower() for n in info.names(state)]
    pose = _pose_fields(names, state)
    gripper, index = _gripper(info, state, names, gripper_key, vectors)
    cameras = tuple(image_keys) if image_keys else tuple(info.camera_keys)
    for key in cameras:
        if key not in info.features:
            raise LeRobotError(
                f"camera key {key!r} is not in the dataset; its cameras are {info.camera_keys}"
            )
        shape = info.shape(key)
        if info.dtype(key) not in ("video", "image") or len(shape) != 3 or 3 not in (shape[0], shape[-1]):
            raise LeRobotError(
                f"{key!r} is {info.dtype(key)} of shape {list(shape)}; a camera key needs dtype video or "
                f"image and shape (H, W, 3); the cameras are {info.camera_keys}"
            )
    used = set(pose.position) | set(pose.orientation) | ({index} if gripper == state else set())
    joints = tuple(i for i, n in enumerate(names) if i not in used and ("joint" in n or not names))
    return FeatureKeys(
        state=state, pose=pose, gripper=gripper, gripper_index=index, cameras=cameras, joints=joints
    )


def _check_vector(info: DatasetInfo, key: str, flag: str, vectors: list[str]) -> None:
    if key not in info.features:
        raise LeRobotError(
            f"{flag} {key!r} is not a feature of the dataset; its vector features are {vectors}"
        )
    dtype, shape = info.dtype(key), info.shape(key)
    if not dtype.startswith(("float", "int", "bool")) or len(shape) != 1:
        raise LeRobotError(
            f"{flag} {key!r} is {dtype} of shape {list(shape)}; it must be a 1-d numeric vector, "
            f"one of {vectors}"
        )


def _find(names: list[str], groups: tuple[tuple[str, ...], ...]) -> tuple[int, ...] | None:
    for group in groups:
        if all(n in names for n in group):
            return tuple(names.index(n) for n in group)
    return None


def _pose_fields(names: list[str], state: str) -> PoseFields:
    position = _find(names, _POSITION_NAMES)
    if position is None:
        raise LeRobotError(
            f"the state {state!r} names no end-effector position (x, y, z or eef_x, eef_y, eef_z); "
            f"its names are {names or 'not given'}. A library needs gripper poses: give a --state-key "
            "whose names hold the end-effector position (joint-only states need forward kinematics first)"
        )
    quat = _find(names, _QUAT_NAMES)
    if quat is not None:
        return PoseFields(position=position, orientation=quat, orientation_kind="quat_wxyz")  # type: ignore[arg-type]
    rpy = _find(names, _RPY_NAMES)
    if rpy is not None:
        return PoseFields(position=position, orientation=rpy, orientation_kind="rpy")  # type: ignore[arg-type]
    return PoseFields(position=position)  # type: ignore[arg-type]


def _gripper(
    info: DatasetInfo, state: str, names: list[str], given: str | None, vectors: list[str]
) -> tuple[str, int]:
    if given:
        key, index = given, None
        if given.endswith("]") and "[" in given:
            key, _, rest = given[:-1].partition("[")
            try:
                index = int(rest)
            except ValueError:
                raise LeRobotError(
                    f"--gripper-key {given!r}: the index in [...] must be an integer"
                ) from None
        elif ":" in given:
            key, _, name = given.partition(":")
            key_names = [n.lower() for n in info.names(key)] if key in info.features else []
            if name.lower() not in key_names:
                raise LeRobotError(
                    f"--gripper-key {given!r}: {key!r} has no element {name!r}; its names are {key_names}"
                )
            index = key_names.index(name.lower())
        _check_vector(info, key, "--gripper-key", vectors)
        size = info.shape(key)[0]
        if index is None:
            if size != 1:
                raise LeRobotError(
                    f"--gripper-key {key!r} has {size} values; name one as {key}[INDEX] (0..{size - 1})"
                )
            index = 0
        if not 0 <= index < size:
            raise LeRobotError(f"--gripper-key {given!r}: index {index} is outside 0..{size - 1}")
        return key, index
    for i, n in enumerate(names):
        if "gripper" in n:
            return state, i
    for key in vectors:
        if "gripper" in key.lower() and info.shape(key) == (1,):
            return key, 0
    raise LeRobotError(
        f"no gripper channel found (no state name or feature key with 'gripper'); give --gripper-key, "
        f"a feature key or KEY[INDEX] of {vectors}; the state's names are {names or 'not given'}"
    )
